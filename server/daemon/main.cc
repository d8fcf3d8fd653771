// limnerd: placeholder until the daemon issue lands; says so and exits non-zero.
#include <cstdio>

int main() {
  std::fprintf(stderr, "limnerd: not yet implemented (see the daemon issue); use `limner colorize`\n");
  return 2;
}

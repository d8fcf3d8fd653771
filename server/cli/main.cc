// limner: the offline CLI and the client of limnerd. Errors print one line
// naming the problem and exit 1.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>

#include "engine/core/check.h"
#include "server/cli/commands.h"
#include "storage/process_memory.h"

int main(int argc, char** argv) {
  limner::storage::ConfigureAllocatorForLargeMaps();
  CLI::App app{"limner: color LiDAR maps from cameras that are not rigidly mounted"};
  app.require_subcommand(1);
  limner::cli::AddColorizeCommand(app);
  limner::cli::AddSynthCommand(app);
  limner::cli::AddEvalCommand(app);
  limner::cli::AddIngestCommand(app);
  limner::cli::AddClientCommands(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const limner::Error& e) {
    std::fprintf(stderr, "limner: error: %s\n", e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "limner: internal error: %s\n", e.what());
    return 1;
  }
  return 0;
}

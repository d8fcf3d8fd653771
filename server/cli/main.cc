// limner: the offline CLI and the client of limnerd. Errors print one line
// naming the problem and exit 1 (usage errors: 2).
#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>

#include "engine/core/check.h"
#include "server/cli/commands.h"
#include "storage/errors.h"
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
    // --help and --version exit 0; a usage error exits 2, apart from bad
    // input (1).
    return app.exit(e) == 0 ? 0 : 2;
  } catch (const limner::Error& e) {
    // The message names the input's file, line, byte or field; the source
    // location and the failed condition are for the daemon's log, not users.
    std::fprintf(stderr, "limner: error: %s\n", limner::storage::UserMessage(e.what()).c_str());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "limner: internal error: %s\n", e.what());
    return 1;
  }
  return 0;
}

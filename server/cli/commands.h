// The `limner` subcommands. Each Add*Command registers its options on the
// app and a callback that runs the command through engine + storage.
#pragma once

namespace CLI {
class App;
}

namespace limner::cli {

void AddColorizeCommand(CLI::App& app);
void AddSynthCommand(CLI::App& app);
void AddEvalCommand(CLI::App& app);
void AddIngestCommand(CLI::App& app);
// upload, wait, export, provenance (HTTP clients of limnerd).
void AddClientCommands(CLI::App& app);

}  // namespace limner::cli

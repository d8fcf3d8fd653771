// limner eval BUNDLE colored.ply [--report report.json]
#include <CLI/CLI.hpp>
#include <cstdio>
#include <memory>

#include "engine/synth/eval.h"
#include "server/cli/commands.h"

namespace limner::cli {

void AddEvalCommand(CLI::App& app) {
  auto o = std::make_shared<EvalOptions>();
  CLI::App* cmd =
      app.add_subcommand("eval", "metrics of a colored map against ground truth (JSON)");
  cmd->add_option("bundle", o->bundle_dir, "synthetic bundle with ground_truth/")->required();
  cmd->add_option("colored", o->colored_path, "colored PLY from limner colorize")->required();
  cmd->add_option("--report", o->report_path, "report.json whose poses to evaluate");
  cmd->callback([o] { std::fputs(EvaluateColoring(*o).c_str(), stdout); });
}

}  // namespace limner::cli

// The client commands: limner upload | wait | export | provenance, driving
// limnerd's REST API (SPEC "REST API").
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "engine/core/check.h"
#include "engine/io/bundle.h"
#include "server/cli/api_client.h"
#include "server/cli/commands.h"

namespace limner::cli {
namespace {

namespace fs = std::filesystem;

void AddServerOptions(CLI::App* cmd, ServerOptions* server) {
  cmd->add_option("--server", server->url, "limnerd base URL (default http://127.0.0.1:8080)");
  cmd->add_option("--token-file", server->token_file, "bearer token file for state changes");
}

// Whitespace-separated fields of each non-comment line, keyed by the field
// at key_index. The numbers go to the server as written, so it parses them
// with the same code as the offline CLI and gets the same doubles.
std::map<std::string, std::vector<std::string>> ReadFields(const std::string& path,
                                                           size_t key_index) {
  std::ifstream in(path, std::ios::binary);
  LIMNER_CHECK(in.good(), path << ": cannot open");
  std::map<std::string, std::vector<std::string>> out;
  std::string line;
  bool first = true;
  while (std::getline(in, line)) {
    if (first && line.compare(0, 3, "\xEF\xBB\xBF") == 0) line.erase(0, 3);
    first = false;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    std::istringstream s(line);
    std::vector<std::string> fields;
    for (std::string f; s >> f;) fields.push_back(f);
    if (fields.size() > key_index) out[fields[key_index]] = fields;
  }
  return out;
}

std::string Join(const std::vector<std::string>& v, size_t from, size_t to, char sep) {
  std::string out;
  for (size_t i = from; i < to && i < v.size(); ++i)
    out += (i > from ? std::string(1, sep) : "") + v[i];
  return out;
}

struct UploadArgs {
  std::string bundle;
  ServerOptions server;
  bool process = false;
  bool no_refine = false;
  std::string merge = "reliability";
  std::string name;
};

void UploadInto(ApiClient& api, const std::string& sid, const UploadArgs& args,
                const Bundle& bundle);

void RunUpload(const UploadArgs& args) {
  const Bundle bundle = LoadBundle(args.bundle);  // checks the bundle before sending anything
  ApiClient api(args.server);
  const std::string name =
      args.name.empty() ? fs::path(args.bundle).filename().string() : args.name;
  const nlohmann::json created =
      nlohmann::json::parse(api.Post("/api/v1/sessions", nlohmann::json{{"name", name}}.dump()));
  const std::string sid = created.at("id").get<std::string>();
  std::fprintf(stderr, "upload: session %s\n", sid.c_str());
  try {
    UploadInto(api, sid, args, bundle);
  } catch (const std::exception&) {
    // A half-uploaded session is of no use to anyone: remove it, best effort.
    try {
      api.Delete("/api/v1/sessions/" + sid);
      std::fprintf(stderr, "upload: failed, session %s removed\n", sid.c_str());
    } catch (const Error& d) {
      std::fprintf(stderr, "upload: failed, and session %s could not be removed: %s\n", sid.c_str(),
                   d.what());
    }
    throw;
  }
  std::printf("%s\n", sid.c_str());
}

void UploadInto(ApiClient& api, const std::string& sid, const UploadArgs& args,
                const Bundle& bundle) {
  const std::string base = "/api/v1/sessions/" + sid;

  std::string format = fs::path(bundle.map_path).extension().string().substr(1);
  for (char& c : format) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  std::fprintf(stderr, "upload: map %s (%.1f MB)\n", bundle.map_path.c_str(),
               fs::file_size(bundle.map_path) / 1e6);
  api.PutFile(base + "/map?format=" + format, bundle.map_path);

  const fs::path dir(args.bundle);
  for (const auto& [camera_name, camera] : bundle.cameras) {
    fs::path file = dir / "cameras" / (camera_name + ".yaml");
    if (!fs::is_regular_file(file)) file = dir / "camera.yaml";
    std::fprintf(stderr, "upload: camera %s (%s)\n", camera_name.c_str(), file.c_str());
    api.PutFile(base + "/cameras/" + QueryEscape(camera_name), file.string());
  }

  const bool pose_form = fs::is_regular_file(dir / "image_poses.txt");
  std::map<std::string, std::vector<std::string>> fields;
  if (pose_form) {
    fields = ReadFields((dir / "image_poses.txt").string(), 0);
  } else {
    api.PutFile(base + "/trajectory", (dir / "trajectory.txt").string());
    api.PutFile(base + "/extrinsic", (dir / "extrinsic.yaml").string());
    fields = ReadFields((dir / "images.txt").string(), 1);
  }
  size_t done = 0;
  for (const BundleImage& image : bundle.images) {
    const std::vector<std::string>& f = fields.at(image.name);
    std::string query = "camera=" + QueryEscape(image.camera);
    if (pose_form)
      query += "&pose=" + QueryEscape(Join(f, 1, 8, ','));
    else
      query += "&timestamp=" + QueryEscape(f.at(0));
    api.PutFile(base + "/images/" + QueryEscape(image.name) + "?" + query, image.path);
    std::fprintf(stderr, "upload: image %zu/%zu %s\n", ++done, bundle.images.size(),
                 image.name.c_str());
  }
  if (args.process) {
    api.Post(base + "/process",
             nlohmann::json{{"refine", !args.no_refine}, {"merge", args.merge}}.dump());
    std::fprintf(stderr, "upload: processing queued (%zu image jobs)\n", bundle.images.size());
  }
}

struct WaitArgs {
  std::string sid;
  ServerOptions server;
  double timeout_s = 0;
};

int RunWait(const WaitArgs& args) {
  ApiClient api(args.server);
  const auto t0 = std::chrono::steady_clock::now();
  std::string last;
  for (;;) {
    const nlohmann::json s = nlohmann::json::parse(api.Get("/api/v1/sessions/" + args.sid));
    const std::string state = s.at("state").get<std::string>();
    const auto& jobs = s.at("jobs");
    char line[256];
    std::snprintf(line, sizeof(line), "wait: %s: %s, jobs %lld/%lld done, %lld failed",
                  args.sid.c_str(), state.c_str(), static_cast<long long>(jobs.at("done")),
                  static_cast<long long>(jobs.at("total")),
                  static_cast<long long>(jobs.at("failed")));
    if (line != last) std::fprintf(stderr, "%s\n", line);
    last = line;
    if (state == "done") {
      std::printf("%s done: %lld of %lld points colored\n", args.sid.c_str(),
                  static_cast<long long>(s.at("colored")), static_cast<long long>(s.at("points")));
      return 0;
    }
    if (state == "failed")
      LIMNER_THROW(args.sid << ": processing failed: " << s.value("error", ""));
    if (state != "processing")
      LIMNER_THROW(args.sid << ": nothing to wait for (state " << state << "): POST process first");
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (args.timeout_s > 0 && elapsed > args.timeout_s)
      LIMNER_THROW(args.sid << ": still processing after " << args.timeout_s << " s");
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
  }
}

}  // namespace

void AddClientCommands(CLI::App& app) {
  auto up = std::make_shared<UploadArgs>();
  CLI::App* cmd = app.add_subcommand("upload", "upload a session bundle to limnerd; prints its id");
  cmd->add_option("bundle", up->bundle, "session bundle directory")->required();
  AddServerOptions(cmd, &up->server);
  cmd->add_flag("--process", up->process, "queue processing after the upload");
  cmd->add_flag("--no-refine", up->no_refine, "with --process: keep the coarse poses");
  cmd->add_option("--merge", up->merge, "with --process: reliability (default), first or mean")
      ->check(CLI::IsMember({"reliability", "first", "mean"}));
  cmd->add_option("--name", up->name, "session name (default: the bundle's directory name)");
  cmd->callback([up] { RunUpload(*up); });

  auto wait = std::make_shared<WaitArgs>();
  cmd = app.add_subcommand("wait", "wait until a session's processing is done");
  cmd->add_option("sid", wait->sid, "session id")->required();
  AddServerOptions(cmd, &wait->server);
  cmd->add_option("--timeout", wait->timeout_s, "give up after this many seconds (0: never)");
  cmd->callback([wait] { RunWait(*wait); });

  struct ExportArgs {
    std::string sid, out, format = "ply";
    ServerOptions server;
  };
  auto ex = std::make_shared<ExportArgs>();
  cmd = app.add_subcommand("export", "download a session's colored map");
  cmd->add_option("sid", ex->sid, "session id")->required();
  cmd->add_option("--out", ex->out, "file to write")->required();
  cmd->add_option("--format", ex->format, "ply (default) or pcd")
      ->check(CLI::IsMember({"ply", "pcd", "las"}));
  AddServerOptions(cmd, &ex->server);
  cmd->callback([ex] {
    ApiClient api(ex->server);
    api.Download("/api/v1/sessions/" + ex->sid + "/export?format=" + ex->format, ex->out);
    std::fprintf(stderr, "export: %s -> %s\n", ex->sid.c_str(), ex->out.c_str());
  });

  struct ProvenanceArgs {
    std::string sid;
    uint64_t index = 0;
    ServerOptions server;
  };
  auto pv = std::make_shared<ProvenanceArgs>();
  cmd = app.add_subcommand("provenance", "print a point's color candidates and the chosen one");
  cmd->add_option("sid", pv->sid, "session id")->required();
  cmd->add_option("index", pv->index, "source_index of the point")
      ->required()
      // CLI11 would wrap "-5" around to 2^64 - 5.
      ->check(CLI::Validator(
          [](std::string& text) {
            // Digits only, and within uint64 (CLI11 would saturate a larger one).
            const bool digits = !text.empty() && text.size() <= 20 &&
                                text.find_first_not_of("0123456789") == std::string::npos &&
                                (text.size() < 20 || text <= "18446744073709551615");
            return digits ? std::string()
                          : "must be a non-negative integer below 2^64, got '" + text + "'";
          },
          "INDEX"));
  AddServerOptions(cmd, &pv->server);
  cmd->callback([pv] {
    ApiClient api(pv->server);
    const std::string body = api.Get("/api/v1/sessions/" + pv->sid + "/points/" +
                                     std::to_string(pv->index) + "/provenance");
    std::printf("%s\n", nlohmann::json::parse(body).dump(2).c_str());
  });
}

}  // namespace limner::cli

// The HTTP side of the client commands (upload, wait, export, provenance):
// one place that speaks to limnerd, turns error documents into
// limner::Error, and keeps httplib.h out of the other CLI files.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

namespace limner::cli {

struct ServerOptions {
  std::string url = "http://127.0.0.1:8080";
  std::string token_file;
};

class ApiClient {
 public:
  explicit ApiClient(const ServerOptions& options);
  ~ApiClient();
  // Each returns the response body; a non-2xx status throws limner::Error
  // with the server's error code and message.
  std::string Get(const std::string& path);
  std::string Post(const std::string& path, const std::string& json);
  std::string PutFile(const std::string& path, const std::string& file);
  std::string PutText(const std::string& path, const std::string& body);
  std::string Delete(const std::string& path);
  // Streams the body into `out_path` (atomically: temp file, then rename).
  void Download(const std::string& path, const std::string& out_path);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

std::string QueryEscape(const std::string& value);

}  // namespace limner::cli

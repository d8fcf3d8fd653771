#include "server/cli/api_client.h"

#include <httplib.h>

#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>

#include "engine/core/check.h"
#include "engine/io/atomic_file.h"

namespace limner::cli {
namespace {

std::string ReadToken(const std::string& path) {
  std::ifstream in(path);
  LIMNER_CHECK(in.good(), path << ": cannot read the token file");
  std::string line;
  std::getline(in, line);
  while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t'))
    line.pop_back();
  LIMNER_CHECK(!line.empty(), path << ": the token file's first line is empty");
  return line;
}

}  // namespace

struct ApiClient::Impl {
  std::string url;
  httplib::Client client;
  httplib::Headers headers;
  explicit Impl(const std::string& u) : url(u), client(u) {}

  std::string Check(const httplib::Result& r, const std::string& what) {
    if (!r) {
      // httplib names only the stage ("Connection", "Read"): say what it means.
      std::string why = httplib::to_string(r.error());
      if (r.error() == httplib::Error::Connection)
        why = "cannot connect (is limnerd running and listening there?)";
      else if (r.error() == httplib::Error::Read)
        why = "the connection closed before the answer was read";
      else if (r.error() == httplib::Error::Write)
        why = "the connection closed while the request was sent";
      LIMNER_THROW(url << ": " << what << ": " << why);
    }
    if (r->status >= 200 && r->status < 300) return r->body;
    std::string code = "http_" + std::to_string(r->status), message = r->body;
    try {
      const nlohmann::json j = nlohmann::json::parse(r->body);
      code = j.at("error").at("code").get<std::string>();
      message = j.at("error").at("message").get<std::string>();
    } catch (...) {
      // Not our error document: show the raw body.
    }
    LIMNER_THROW(what << ": HTTP " << r->status << " " << code << ": " << message);
  }
};

ApiClient::ApiClient(const ServerOptions& options) : impl_(std::make_unique<Impl>(options.url)) {
  LIMNER_CHECK(impl_->client.is_valid(), "--server '" << options.url << "' is not a valid URL");
  impl_->client.set_connection_timeout(10, 0);
  impl_->client.set_read_timeout(600, 0);
  impl_->client.set_write_timeout(600, 0);
  impl_->client.set_keep_alive(true);
  // Paths and queries are escaped by the commands (QueryEscape).
  impl_->client.set_url_encode(false);
  if (!options.token_file.empty())
    impl_->headers.emplace("Authorization", "Bearer " + ReadToken(options.token_file));
}

ApiClient::~ApiClient() = default;

std::string ApiClient::Get(const std::string& path) {
  return impl_->Check(impl_->client.Get(path.c_str(), impl_->headers), "GET " + path);
}

std::string ApiClient::Post(const std::string& path, const std::string& json) {
  return impl_->Check(impl_->client.Post(path.c_str(), impl_->headers, json, "application/json"),
                      "POST " + path);
}

std::string ApiClient::Delete(const std::string& path) {
  return impl_->Check(impl_->client.Delete(path.c_str(), impl_->headers), "DELETE " + path);
}

std::string ApiClient::PutText(const std::string& path, const std::string& body) {
  return impl_->Check(
      impl_->client.Put(path.c_str(), impl_->headers, body, "application/octet-stream"),
      "PUT " + path);
}

std::string ApiClient::PutFile(const std::string& path, const std::string& file) {
  auto in = std::make_shared<std::ifstream>(file, std::ios::binary);
  LIMNER_CHECK(in->good(), file << ": cannot open");
  in->seekg(0, std::ios::end);
  const size_t size = static_cast<size_t>(in->tellg());
  in->seekg(0);
  // Streamed in blocks: maps can be far larger than memory.
  auto provider = [in](size_t offset, size_t length, httplib::DataSink& sink) {
    char buffer[1 << 16];
    in->seekg(static_cast<std::streamoff>(offset));
    const size_t n = std::min(length, sizeof(buffer));
    in->read(buffer, static_cast<std::streamsize>(n));
    const size_t got = static_cast<size_t>(in->gcount());
    return got > 0 && sink.write(buffer, got);
  };
  return impl_->Check(
      impl_->client.Put(path.c_str(), impl_->headers, size, provider, "application/octet-stream"),
      "PUT " + path + " (" + file + ")");
}

void ApiClient::Download(const std::string& path, const std::string& out_path) {
  AtomicFile file(out_path);
  std::string error_body;
  int status = 0;
  auto result = impl_->client.Get(
      path.c_str(), impl_->headers,
      [&](const httplib::Response& r) {
        status = r.status;
        return true;
      },
      [&](const char* data, size_t length) {
        if (status >= 200 && status < 300)
          file.stream().write(data, static_cast<std::streamsize>(length));
        else
          error_body.append(data, length);
        return true;
      });
  if (result && (status < 200 || status >= 300)) {
    result->body = error_body;
    impl_->Check(result, "GET " + path);
  }
  impl_->Check(result, "GET " + path);
  file.Commit();
}

std::string QueryEscape(const std::string& value) {
  static const char* hex = "0123456789ABCDEF";
  std::string out;
  for (unsigned char c : value) {
    if (std::isalnum(c) || c == '-' || c == '.' || c == '_' || c == '~' || c == ',') {
      out += static_cast<char>(c);
    } else {
      out += '%';
      out += hex[c >> 4];
      out += hex[c & 15];
    }
  }
  return out;
}

}  // namespace limner::cli

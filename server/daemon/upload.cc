#include "server/daemon/upload.h"

#include <cstdio>
#include <fstream>
#include <functional>

#include "server/daemon/api_error.h"

namespace limner::daemon {
namespace {

[[noreturn]] void TooLarge(uint64_t limit) {
  throw ApiError(413, "payload_too_large",
                 "request body exceeds this route's limit of " + std::to_string(limit) + " bytes");
}

// Streams the body to sink; returns its size. Throws 413 / 400.
uint64_t Receive(const httplib::Request& req, const httplib::ContentReader& reader, uint64_t limit,
                 const std::function<bool(const char*, size_t)>& sink) {
  if (req.has_header("Content-Length")) {
    const std::string value = req.get_header_value("Content-Length");
    uint64_t n = 0;
    try {
      n = std::stoull(value);
    } catch (...) {
      throw ApiError(400, "bad_request", "Content-Length '" + value + "' is not a number");
    }
    if (n > limit + kDrainBytes) TooLarge(limit);
  }
  // RFC 9112: a request with neither Content-Length nor chunked encoding has
  // no body. httplib would instead read until the client closes, holding a
  // worker for the whole read timeout.
  if (!HasBody(req)) return 0;
  uint64_t total = 0;
  bool over = false, sink_failed = false;
  const bool ok = reader([&](const char* data, size_t length) {
    total += length;
    if (total > limit) {
      over = true;
      return total <= limit + kDrainBytes;
    }
    if (!sink(data, length)) {
      sink_failed = true;
      return false;
    }
    return true;
  });
  if (over) TooLarge(limit);
  if (sink_failed) throw std::runtime_error("upload: write failed (disk full?)");
  if (!ok)
    throw ApiError(400, "bad_body",
                   "request body could not be read after " + std::to_string(total) +
                       " bytes (connection closed or bad chunked encoding)");
  return total;
}

}  // namespace

bool HasBody(const httplib::Request& req) {
  return req.has_header("Content-Length") ||
         req.get_header_value("Transfer-Encoding").find("chunked") != std::string::npos;
}

uint64_t ReceiveToFile(const httplib::Request& req, const httplib::ContentReader& reader,
                       const std::string& path, uint64_t limit) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw std::runtime_error(path + ": cannot create upload file");
  try {
    const uint64_t n = Receive(req, reader, limit, [&](const char* data, size_t length) {
      out.write(data, static_cast<std::streamsize>(length));
      return static_cast<bool>(out);
    });
    out.close();
    if (!out) throw std::runtime_error(path + ": write failed (disk full?)");
    return n;
  } catch (...) {
    out.close();
    std::remove(path.c_str());
    throw;
  }
}

std::string ReceiveToString(const httplib::Request& req, const httplib::ContentReader& reader,
                            uint64_t limit) {
  std::string body;
  Receive(req, reader, limit, [&](const char* data, size_t length) {
    body.append(data, length);
    return true;
  });
  return body;
}

}  // namespace limner::daemon

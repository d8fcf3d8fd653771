// Responses compressed once and served many times. httplib compresses
// set_content() bodies of text types on every request, and prefers brotli
// at its slowest setting (seconds for a 500 kB bundle): what is served
// repeatedly (the viewer's bundle, hierarchy.json, tiles) is gzipped once
// here and sent through a sized content provider, which httplib leaves
// alone and answers Range requests on.
#pragma once

#include <httplib.h>

#include <memory>
#include <string>

namespace limner::daemon {

// gzip of data (httplib's own compressor, so zlib comes with httplib);
// "" on failure.
std::string Gzip(const std::string& data);

struct Payload {
  std::string body;
  std::string gzip;  // empty when compression does not pay (> 90 % of body)
};
std::shared_ptr<const Payload> MakePayload(std::string body);

// The gzip copy when the client accepts gzip and asked for no range, else
// the identity bytes; leaves res.status unset so httplib answers 200 / 206.
void SendPayload(const httplib::Request& req, httplib::Response& res,
                 std::shared_ptr<const Payload> payload, const std::string& content_type);

}  // namespace limner::daemon

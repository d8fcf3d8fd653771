// Request bodies, streamed with a byte limit that holds whether or not the
// client sent Content-Length (httplib only checks the header; chunked and
// length-less bodies would otherwise be unbounded).
#pragma once

#include <cstdint>
#include <string>

#include "server/daemon/router.h"

namespace limner::daemon {

// Content-Length or chunked encoding present (otherwise there is no body).
bool HasBody(const httplib::Request& req);

// Streams the body to `path`; throws ApiError 413 past `limit` bytes (the
// partial file is removed) and 400 when the body cannot be read.
uint64_t ReceiveToFile(const httplib::Request& req, const httplib::ContentReader& reader,
                       const std::string& path, uint64_t limit);
std::string ReceiveToString(const httplib::Request& req, const httplib::ContentReader& reader,
                            uint64_t limit);

}  // namespace limner::daemon

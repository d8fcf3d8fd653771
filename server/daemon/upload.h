// Request bodies, streamed with a byte limit that holds whether or not the
// client sent Content-Length (httplib only checks the header; chunked and
// length-less bodies would otherwise be unbounded).
#pragma once

#include <cstdint>
#include <string>

#include "server/daemon/router.h"

namespace limner::daemon {

// httplib keeps the connection open after a handler returns, so an unread
// rest of the body would be parsed as the next request (a keep-alive client
// would get a junk answer to its next call). Bodies over a route's limit are
// therefore read and dropped up to this much more before the 413; only
// larger ones are cut off.
constexpr uint64_t kDrainBytes = 256ull << 20;

// Content-Length or chunked encoding present (otherwise there is no body).
bool HasBody(const httplib::Request& req);

// Streams the body to `path`; throws ApiError 413 past `limit` bytes (the
// partial file is removed) and 400 when the body cannot be read.
uint64_t ReceiveToFile(const httplib::Request& req, const httplib::ContentReader& reader,
                       const std::string& path, uint64_t limit);
std::string ReceiveToString(const httplib::Request& req, const httplib::ContentReader& reader,
                            uint64_t limit);

}  // namespace limner::daemon

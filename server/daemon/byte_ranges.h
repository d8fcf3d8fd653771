// Range requests answered by the daemon itself. httplib 0.11 (Debian 12)
// applies a request's parsed Range to whatever the handler answers, error
// bodies included, and sizes a range that starts past the end as a huge
// Content-Length with an empty body; its multipart answers label each part
// with a total of 0. So every sized body goes through SendRanged, which
// serves one satisfiable range as 206, answers 416 with `Content-Range:
// bytes */N` and a JSON error for one that is not, and serves several ranges
// as the whole body with 200 (RFC 9110 lets a server ignore Range).
#pragma once

#include <httplib.h>

#include <functional>
#include <string>

namespace limner::daemon {

// Writes up to `length` bytes of the body from `offset` (absolute) to sink.
using BodyProvider = std::function<bool(size_t offset, size_t length, httplib::DataSink& sink)>;

void SendRanged(const httplib::Request& req, httplib::Response& res, size_t size,
                const std::string& content_type, BodyProvider provider);

// Forgets the request's parsed Range so that httplib leaves this response's
// body whole (JSON errors).
void IgnoreRanges(const httplib::Request& req);

}  // namespace limner::daemon

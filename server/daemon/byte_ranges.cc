#include "server/daemon/byte_ranges.h"

#include "server/daemon/router.h"

namespace limner::daemon {

void IgnoreRanges(const httplib::Request& req) {
  // httplib's Request is a non-const object in its connection loop and the
  // handler only sees it as const: clearing the parsed ranges is defined, and
  // is the one way to stop httplib re-slicing the response.
  const_cast<httplib::Request&>(req).ranges.clear();
}

void SendRanged(const httplib::Request& req, httplib::Response& res, size_t size,
                const std::string& content_type, BodyProvider provider) {
  const httplib::Ranges ranges = req.ranges;
  IgnoreRanges(req);
  res.set_header("Accept-Ranges", "bytes");
  size_t first = 0, last = size ? size - 1 : 0;
  if (ranges.size() == 1) {
    const auto [a, b] = ranges.front();  // -1 = absent: "a-", "-b" (suffix)
    bool satisfiable = size > 0;
    if (a < 0) {
      satisfiable = satisfiable && b > 0;
      first = b > 0 && static_cast<size_t>(b) < size ? size - static_cast<size_t>(b) : 0;
    } else {
      satisfiable = satisfiable && static_cast<size_t>(a) < size && (b < 0 || b >= a);
      first = static_cast<size_t>(a);
      if (b >= 0 && static_cast<size_t>(b) < last) last = static_cast<size_t>(b);
    }
    if (!satisfiable) {
      res.set_header("Content-Range", "bytes */" + std::to_string(size));
      SendError(res, 416, "range_not_satisfiable",
                "Range '" + req.get_header_value("Range") + "' lies outside the " +
                    std::to_string(size) + "-byte body");
      return;
    }
    res.status = 206;
    res.set_header("Content-Range", "bytes " + std::to_string(first) + "-" + std::to_string(last) +
                                        "/" + std::to_string(size));
  }
  const size_t length = size ? last - first + 1 : 0;
  if (length == 0) {
    res.set_content("", content_type);
    return;
  }
  res.set_content_provider(length, content_type,
                           [first, provider](size_t offset, size_t n, httplib::DataSink& sink) {
                             try {  // an exception in a provider would end the process
                               return provider(first + offset, n, sink);
                             } catch (...) {
                               return false;
                             }
                           });
}

}  // namespace limner::daemon

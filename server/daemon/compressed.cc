#include "server/daemon/compressed.h"

#include "server/daemon/byte_ranges.h"

namespace limner::daemon {

std::string Gzip(const std::string& data) {
  httplib::detail::gzip_compressor gz;
  std::string out;
  const bool ok = gz.compress(data.data(), data.size(), true, [&](const char* p, size_t n) {
    out.append(p, n);
    return true;
  });
  return ok ? out : std::string();
}

std::shared_ptr<const Payload> MakePayload(std::string body) {
  auto p = std::make_shared<Payload>();
  p->body = std::move(body);
  std::string z = Gzip(p->body);
  if (!z.empty() && z.size() * 10 <= p->body.size() * 9) p->gzip = std::move(z);
  return p;
}

void SendPayload(const httplib::Request& req, httplib::Response& res,
                 std::shared_ptr<const Payload> payload, const std::string& content_type) {
  // Ranges address the identity bytes, whatever the Accept-Encoding.
  const bool gzip = !payload->gzip.empty() && !req.has_header("Range") &&
                    req.get_header_value("Accept-Encoding").find("gzip") != std::string::npos;
  if (gzip) res.set_header("Content-Encoding", "gzip");
  res.set_header("Vary", "Accept-Encoding");
  const size_t size = gzip ? payload->gzip.size() : payload->body.size();
  SendRanged(req, res, size, content_type,
             [payload, gzip](size_t offset, size_t length, httplib::DataSink& sink) {
               const std::string& bytes = gzip ? payload->gzip : payload->body;
               return sink.write(bytes.data() + offset, length);
             });
}

}  // namespace limner::daemon

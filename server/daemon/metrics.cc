#include "server/daemon/metrics.h"

#include <cstdio>
#include <sstream>

namespace limner::daemon {
namespace {

const std::vector<double>& Bounds() {
  static const std::vector<double> bounds = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1,
                                             0.25,  0.5,    1,     2.5,  5,     10,   30};
  return bounds;
}

std::string Escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '\\' || c == '"') out += '\\';
    if (c == '\n') {
      out += "\\n";
      continue;
    }
    out += c;
  }
  return out;
}

std::string Number(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

std::string Bound(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%g", v);
  return buf;
}

}  // namespace

void Metrics::RecordRequest(const std::string& route, const std::string& method, int status,
                            double seconds) {
  std::lock_guard<std::mutex> lock(mutex_);
  ++requests_[{route, method, status}];
  Histogram& h = latency_[route];
  if (h.buckets.empty()) h.buckets.assign(Bounds().size(), 0);
  for (size_t i = 0; i < Bounds().size(); ++i)
    if (seconds <= Bounds()[i]) ++h.buckets[i];
  ++h.count;
  h.sum += seconds;
}

void Metrics::AddGaugeSource(GaugeSource source) {
  std::lock_guard<std::mutex> lock(mutex_);
  gauge_sources_.push_back(std::move(source));
}

std::string Metrics::Render(
    const std::vector<std::pair<std::string, double>>& caller_gauges) const {
  std::ostringstream out;
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<std::pair<std::string, double>> gauges = caller_gauges;
  for (const GaugeSource& source : gauge_sources_) {
    std::vector<std::pair<std::string, double>> more = source();
    gauges.insert(gauges.end(), more.begin(), more.end());
  }
  out << "# HELP limnerd_http_requests_total HTTP requests by route, method and status.\n"
      << "# TYPE limnerd_http_requests_total counter\n";
  for (const auto& [key, n] : requests_) {
    const auto& [route, method, status] = key;
    out << "limnerd_http_requests_total{route=\"" << Escape(route) << "\",method=\"" << method
        << "\",status=\"" << status << "\"} " << n << "\n";
  }
  out << "# HELP limnerd_http_request_duration_seconds Request latency by route.\n"
      << "# TYPE limnerd_http_request_duration_seconds histogram\n";
  for (const auto& [route, h] : latency_) {
    const std::string label = "route=\"" + Escape(route) + "\"";
    for (size_t i = 0; i < Bounds().size(); ++i)
      out << "limnerd_http_request_duration_seconds_bucket{" << label << ",le=\""
          << Bound(Bounds()[i]) << "\"} " << h.buckets[i] << "\n";
    out << "limnerd_http_request_duration_seconds_bucket{" << label << ",le=\"+Inf\"} " << h.count
        << "\n";
    out << "limnerd_http_request_duration_seconds_sum{" << label << "} " << Number(h.sum) << "\n";
    out << "limnerd_http_request_duration_seconds_count{" << label << "} " << h.count << "\n";
  }
  std::string last_family;
  for (const auto& [name, value] : gauges) {
    const std::string family = name.substr(0, name.find('{'));
    if (family != last_family) {
      out << "# TYPE " << family << " gauge\n";
      last_family = family;
    }
    out << name << " " << Number(value) << "\n";
  }
  return out.str();
}

}  // namespace limner::daemon

// Prometheus text exposition: requests by route and status, a latency
// histogram per route, plus gauges the caller supplies (jobs, points).
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <string>
#include <tuple>
#include <vector>

namespace limner::daemon {

class Metrics {
 public:
  void RecordRequest(const std::string& route, const std::string& method, int status,
                     double seconds);
  // gauges: (name with labels, value), rendered after the request metrics.
  std::string Render(const std::vector<std::pair<std::string, double>>& gauges) const;
  // More gauges, from a part of the daemon the /metrics route cannot see (the
  // HTTP server's worker pool); called by every Render, after `gauges`.
  using GaugeSource = std::function<std::vector<std::pair<std::string, double>>()>;
  void AddGaugeSource(GaugeSource source);

 private:
  struct Histogram {
    std::vector<uint64_t> buckets;  // cumulative counts per bound
    uint64_t count = 0;
    double sum = 0;
  };
  mutable std::mutex mutex_;
  std::map<std::tuple<std::string, std::string, int>, uint64_t> requests_;
  std::map<std::string, Histogram> latency_;
  std::vector<GaugeSource> gauge_sources_;
};

}  // namespace limner::daemon

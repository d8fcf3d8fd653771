// Ingest throughput of the tile store on a big binary PLY:
//   ingest_benchmark MAP.ply STORE_DIR [--buffer-mb N] [--tile-size M] [--normals]
// Prints the raw reader rate (the floor any ingest pays), the ingest rate
// (tiles + LOD + index, durable) and optionally the normals stage, each in
// M points/s of wall time and of CPU time (the machine is shared, so wall
// time alone mixes in other engineers' load). Run under /usr/bin/time -v for
// the peak RSS. Not a google-benchmark: one ingest of 20 M points is the
// measurement, repeating it would only measure the page cache.
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "engine/io/point_reader.h"
#include "storage/candidate_store.h"
#include "storage/ingest.h"
#include "storage/tile_cache.h"
#include "storage/tile_normals.h"
#include "storage/tile_store.h"

namespace {

double CpuSeconds() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return ru.ru_utime.tv_sec + ru.ru_stime.tv_sec +
         1e-6 * (ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
}

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s MAP STORE_DIR [--buffer-mb N] [--tile-size M] [--normals]\n",
                 argv[0]);
    return 2;
  }
  const std::string map = argv[1], dir = argv[2];
  limner::storage::IngestOptions options;
  bool normals = false, reader_only = false, candidates = false;
  for (int i = 3; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--buffer-mb") && i + 1 < argc)
      options.buffer_mb = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--tile-size") && i + 1 < argc)
      options.tile_size_m = std::atof(argv[++i]);
    else if (!std::strcmp(argv[i], "--normals"))
      normals = true;
    else if (!std::strcmp(argv[i], "--reader-only"))
      reader_only = true;
    else if (!std::strcmp(argv[i], "--no-lod"))
      options.build_lod = false;
    else if (!std::strcmp(argv[i], "--candidates"))
      candidates = true;
  }
  try {
    {
      const double w0 = Now(), c0 = CpuSeconds();
      auto reader = limner::OpenPointReader(map);
      limner::PointCloud chunk;
      uint64_t n = 0;
      for (;;) {
        chunk.positions.clear();
        chunk.intensity.clear();
        chunk.timestamp.clear();
        const size_t got = reader->ReadChunk(options.chunk_points, &chunk);
        if (got == 0) break;
        n += got;
      }
      const double w = Now() - w0, c = CpuSeconds() - c0;
      std::printf("reader:  %.2f M points in %.2f s wall (%.2f M pts/s), %.2f s cpu\n", n / 1e6, w,
                  n / 1e6 / w, c);
    }
    if (reader_only) return 0;
    const double w0 = Now(), c0 = CpuSeconds();
    const limner::storage::IngestResult r = limner::storage::IngestMap(map, dir, options);
    const double w = Now() - w0, c = CpuSeconds() - c0;
    std::printf(
        "ingest:  %.2f M points -> %zu tiles, %zu LOD nodes in %.2f s wall (read %.2f, finalize "
        "%.2f = tiles %.2f + sync %.2f): %.2f M pts/s wall, %.2f s cpu (%.2f M pts per cpu-s), "
        "spilled %.0f MB\n",
        r.points / 1e6, r.tiles, r.lod_nodes, w, r.read_seconds, r.finalize_seconds,
        r.tiles_seconds, r.sync_seconds, r.points / 1e6 / w, c, r.points / 1e6 / c,
        r.spilled_bytes / 1048576.0);
    if (normals) {
      limner::storage::TileStore store(dir);
      limner::storage::TileCache cache(store, size_t{512} << 20);
      const double c1 = CpuSeconds();
      const auto n = limner::storage::EstimateTileNormals(store, &cache, {});
      const auto s = cache.stats();
      std::printf(
          "normals: %.2f M points in %.2f s wall (%.2f M pts/s), %.2f s cpu, halo %.2f M, "
          "cache hits %llu misses %llu\n",
          n.points / 1e6, n.seconds, n.points / 1e6 / n.seconds, CpuSeconds() - c1,
          n.halo_points / 1e6, static_cast<unsigned long long>(s.hits),
          static_cast<unsigned long long>(s.misses));
    }
    if (candidates) {
      // Two image jobs that each saw a third of the map, then warm
      // provenance lookups of random points.
      limner::storage::TileStore store(dir);
      limner::storage::TileCache cache(store, size_t{512} << 20);
      limner::storage::CandidateStore cs(store, &cache);
      std::mt19937 rng(1);
      for (uint16_t im = 0; im < 2; ++im) {
        limner::CandidateList list;
        for (uint32_t p = 0; p < store.point_count(); ++p) {
          if (rng() % 3) continue;
          limner::Candidate c{};
          c.point = p;
          c.image = im;
          c.rgb[0] = static_cast<uint8_t>(p);
          c.score = static_cast<float>(rng() % 1000) / 1000;
          list.push_back(c);
        }
        const auto r = cs.AddImage(im, list, {});
        std::printf("image %d: %zu candidates into %zu tiles in %.2f s\n", im, r.candidates,
                    r.tiles_touched, r.seconds);
      }
      std::vector<double> ms;
      for (int k = 0; k < 2000; ++k) {
        const uint32_t s = rng() % store.point_count();
        const double t0 = Now();
        const auto prov = cs.Lookup(s);
        ms.push_back(1e3 * (Now() - t0));
        if (prov.source_index != s) return 1;
      }
      std::sort(ms.begin(), ms.end());
      std::printf("provenance: median %.3f ms, p95 %.3f ms, max %.3f ms over %zu lookups\n",
                  ms[ms.size() / 2], ms[ms.size() * 95 / 100], ms.back(), ms.size());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ingest_benchmark: %s\n", e.what());
    return 1;
  }
  return 0;
}

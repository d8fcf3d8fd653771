#include "service/store_colorizer.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <mutex>
#include <sstream>

#include "engine/color/exposure.h"
#include "engine/color/scene.h"
#include "engine/color/scoring.h"
#include "engine/core/check.h"
#include "engine/core/clock.h"
#include "engine/core/parallel.h"
#include "engine/io/atomic_file.h"
#include "engine/io/ply_io.h"
#include "storage/candidate_spill.h"
#include "storage/process_memory.h"
#include "storage/spatial_index.h"
#include "storage/store_layout.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"

namespace limner::service {
// The service layer is built on the tile store's types.
using namespace storage;  // NOLINT(build/namespaces)
namespace fs = std::filesystem;
namespace {

// Identifies the map file an ingest read: a changed file (size or
// modification time) at the same path is a different map.
std::string MapFingerprint(const std::string& map_path) {
  struct stat st {};
  LIMNER_CHECK(::stat(map_path.c_str(), &st) == 0,
               map_path << ": cannot read: " << std::strerror(errno));
  std::error_code ec;
  const fs::path abs = fs::weakly_canonical(map_path, ec);
  std::ostringstream s;
  s << (ec ? map_path : abs.string()) << "\n"
    << st.st_size << "\n"
    << st.st_mtim.tv_sec << "." << st.st_mtim.tv_nsec << "\n";
  return s.str();
}

std::string ReadSmallFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return "";
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

std::string FingerprintPath(const std::string& dir) {
  return storage::StoreLayout(dir).fingerprint();
}

// The scenes of one image cut from the store: the frustum query names the
// tiles that can hold kept points; only those are read (through the cache),
// culled exactly as the in-memory path culls, and put in source_index order.
class StoreSceneSource : public SceneSource {
 public:
  StoreSceneSource(const TileStore& store, const SpatialIndex& index, TileCache* cache,
                   const Eigen::Vector3d& origin)
      : store_(store), index_(index), cache_(cache), origin_(origin) {}

  void Extract(const Camera& camera, const Rigid3d& world_from_camera, const SceneOptions& options,
               Scene* scene) const override {
    FrustumQuery q;
    q.min_range_m = options.min_range_m;
    q.max_range_m = options.max_range_m;
    q.margin_px = options.frustum_margin_px;
    const FrustumResult hits = index_.QueryFrustum(camera, world_from_camera, q);
    *scene = Scene();
    // The previous scene of this job (the alignment's, the last strip's)
    // is gone by now: its pages go back before this one is built, or a
    // job's peak would be two scenes.
    ReleaseFreedMemory();
    scene->origin = origin_;
    // Reserved for every point of the tiles hit: an upper bound that costs
    // address space only (untouched pages are never resident), where
    // growing by doubling would copy a huge scene and keep up to twice its
    // size resident.
    size_t bound = 0;
    for (uint32_t id : hits.tiles) bound += store_.tile(id).point_count;
    scene->point_ids.reserve(bound);
    scene->positions.reserve(bound);
    scene->normals.reserve(bound);
    scene->spacing.reserve(bound);
    if (store_.has_intensity()) scene->intensity.reserve(bound);
    SurfaceGeometry g;
    std::string buffer;
    for (uint32_t id : hits.tiles) {
      const auto tile = cache_->Get(id);
      ReadTileGeometry(store_, cache_, id, &g, &buffer);
      ExtractSceneWithIds(g, tile->intensity.empty() ? nullptr : &tile->intensity,
                          tile->source_index.data(), camera, world_from_camera, options, scene);
    }
    SortSceneByPointId(scene);
  }

  size_t EstimatePoints(const Camera& camera, const Rigid3d& world_from_camera,
                        const SceneOptions& options) const override {
    FrustumQuery q;
    q.min_range_m = options.min_range_m;
    q.max_range_m = options.max_range_m;
    q.margin_px = options.frustum_margin_px;
    size_t n = 0;
    for (uint32_t id : index_.QueryFrustum(camera, world_from_camera, q).tiles)
      n += store_.tile(id).point_count;
    return n;
  }

 private:
  const TileStore& store_;
  const SpatialIndex& index_;
  TileCache* cache_;
  Eigen::Vector3d origin_;
};

constexpr size_t kPlyRecord = kColoredPlyRecordBytes;

void PwriteAll(int fd, const char* data, size_t bytes, uint64_t offset, const std::string& path) {
  while (bytes > 0) {
    const ssize_t w = ::pwrite(fd, data, bytes, static_cast<off_t>(offset));
    LIMNER_CHECK(w > 0 || (w < 0 && errno == EINTR),
                 path << ": write failed: " << std::strerror(errno));
    if (w < 0) continue;
    data += w, bytes -= static_cast<size_t>(w), offset += static_cast<uint64_t>(w);
  }
}

// Every point's usable views in one tile, grouped per point as
// EstimateExposureGains groups them over the whole map.
void AddTileExposure(const std::vector<CandidateList>& per_image, const TileData& tile,
                     ExposurePairs* pairs) {
  struct View {
    uint32_t index;
    ExposureView view;
  };
  std::vector<View> views;
  for (size_t im = 0; im < per_image.size(); ++im)
    for (const Candidate& c : per_image[im])
      if (UsableForExposure(c)) {
        ExposureView v = MakeExposureView(c);
        v.image = static_cast<uint16_t>(im);
        views.push_back({c.point, v});
      }
  std::stable_sort(views.begin(), views.end(), [](const View& a, const View& b) {
    return a.index != b.index ? a.index < b.index : a.view.image < b.view.image;
  });
  std::vector<ExposureView> group;
  for (size_t b = 0; b < views.size();) {
    size_t e = b;
    group.clear();
    while (e < views.size() && views[e].index == views[b].index) group.push_back(views[e++].view);
    pairs->AddPoint(tile.source_index[views[b].index], group.data(), group.size());
    b = e;
  }
}

}  // namespace

PrepareStoreResult PrepareColoringStore(const std::string& map_path, const std::string& store_dir,
                                        const ColorizeOptions& colorize,
                                        const PrepareStoreOptions& options) {
  auto say = [&](const std::string& line) {
    if (options.log)
      options.log(line);
    else if (options.progress)
      std::fprintf(stderr, "%s\n", line.c_str());
  };
  PrepareStoreResult r;
  const std::string fingerprint = MapFingerprint(map_path);
  fs::create_directories(store_dir);
  const StoreStatus status = InspectStore(store_dir);
  const bool same_map = status.complete && ReadSmallFile(FingerprintPath(store_dir)) == fingerprint;
  if (!same_map) {
    const auto t0 = std::chrono::steady_clock::now();
    say("colorize: ingesting " + map_path + " into the tile store " + store_dir);
    // The fingerprint goes first and the spilled jobs of another map with it:
    // neither may outlive the ingest they belong to.
    std::error_code ec;
    fs::remove(FingerprintPath(store_dir), ec);
    fs::remove_all(storage::StoreLayout(store_dir).runs_dir(), ec);
    IngestOptions io = options.ingest;
    io.threads = options.threads;
    const IngestResult ingest = IngestMap(map_path, store_dir, io);
    ReleaseFreedMemory();
    WriteFileAtomically(FingerprintPath(store_dir), fingerprint);
    r.ingested = true;
    r.restarted = status.exists && !status.complete;
    r.ingest_seconds = MsSince(t0) / 1000.0;
    char line[160];
    std::snprintf(line, sizeof(line), "colorize: ingested %llu points into %zu tiles in %.1f s",
                  static_cast<unsigned long long>(ingest.points), ingest.tiles, r.ingest_seconds);
    say(line);
  }
  const TileStore store(store_dir);
  r.points = store.point_count();
  TileNormalOptions no = options.normals;
  no.normals.neighbors = colorize.normals.neighbors;
  no.normals.threads = options.threads;
  TileCache cache(store, TileCache::MegabytesToBytes(options.cache_mb));
  if (options.estimate_normals && !TileNormalsComplete(store, no)) {
    say("colorize: estimating normals for " + std::to_string(store.point_count()) + " points");
    const TileNormalResult n = EstimateTileNormals(store, &cache, no);
    ReleaseFreedMemory();
    r.normal_tiles = n.tiles;
    r.normals_seconds = n.seconds;
    char line[400];
    std::snprintf(
        line, sizeof(line),
        "colorize: normals of %zu tiles (%llu points, %llu halo) in %.1f s, %.2f M points/s "
        "(thread-seconds: gather %.1f, k-NN + fit %.1f, write %.1f)",
        n.tiles, static_cast<unsigned long long>(n.points),
        static_cast<unsigned long long>(n.halo_points), n.seconds,
        n.points / 1e6 / std::max(1e-9, n.seconds), n.gather_seconds, n.fit_seconds,
        n.write_seconds);
    say(line);
  }
  return r;
}

CandidateLoader SpillFileLoader(std::function<std::string(size_t image)> path_of) {
  return [path_of = std::move(path_of)](size_t image, size_t max_chunk,
                                        const CandidateConsumer& consume) {
    CandidateSpillReader reader(path_of(image));
    CandidateList chunk;
    while (reader.ReadChunk(max_chunk, &chunk)) consume(&chunk);
  };
}

CandidateLoader InMemoryLoader(const std::vector<CandidateList>* lists) {
  return [lists](size_t image, size_t max_chunk, const CandidateConsumer& consume) {
    const CandidateList& all = lists->at(image);
    CandidateList chunk;
    for (size_t b = 0; b < all.size(); b += max_chunk) {
      chunk.assign(all.begin() + b, all.begin() + std::min(all.size(), b + max_chunk));
      consume(&chunk);
    }
  };
}

StoreColorizer::StoreColorizer(const std::string& store_dir, const ColorizeOptions& options,
                               size_t cache_mb)
    : options_(options) {
  options_.Validate();
  store_ = std::make_unique<TileStore>(store_dir);
  LIMNER_CHECK(store_->point_count() < (1ull << 32),
               store_dir << ": maps of 2^32 points or more are not supported");
  index_ = std::make_unique<SpatialIndex>(*store_);
  cache_ = std::make_unique<TileCache>(*store_, TileCache::MegabytesToBytes(cache_mb));
  candidates_ = std::make_unique<CandidateStore>(*store_, cache_.get());
  const Eigen::AlignedBox3d box = store_->bounds();
  origin_ = box.isEmpty() ? Eigen::Vector3d::Zero() : MapOrigin(box.min(), box.max());
}

StoreColorizer::~StoreColorizer() = default;

uint64_t StoreColorizer::points() const { return store_->point_count(); }

template <typename Job>
ImageResult StoreColorizer::RunBounded(const Camera& camera, const Rigid3d& world_from_camera,
                                       const Job& job) const {
  const StoreSceneSource scenes(*store_, *index_, cache_.get(), origin_);
  const bool huge =
      options_.max_scene_points > 0 &&
      scenes.EstimatePoints(camera, world_from_camera, AlignmentSceneOptions(options_)) >
          options_.max_scene_points;
  std::unique_lock<std::shared_mutex> alone(huge_job_mutex_, std::defer_lock);
  std::shared_lock<std::shared_mutex> shared(huge_job_mutex_, std::defer_lock);
  if (huge)
    alone.lock();
  else
    shared.lock();
  ImageResult r = job(scenes);
  ReleaseFreedMemory();
  return r;
}

ImageResult StoreColorizer::RunImage(const BundleImage& image, const Camera& camera, size_t index,
                                     CandidateList* candidates) const {
  return RunBounded(camera, image.world_from_camera_coarse, [&](const SceneSource& scenes) {
    return RunImageJob(scenes, image, camera, index, options_, candidates);
  });
}

ImageResult StoreColorizer::RunImage(const BundleImage& image, const Camera& camera, size_t index,
                                     const CandidateSink& sink) const {
  return RunBounded(camera, image.world_from_camera_coarse, [&](const SceneSource& scenes) {
    return RunImageJob(scenes, image, camera, index, options_, sink);
  });
}

ImageResult StoreColorizer::RecolorImage(const BundleImage& image, const Camera& camera,
                                         size_t index, const ImageResult& result,
                                         const CandidateSink& sink) const {
  return RunBounded(camera, result.world_from_camera, [&](const SceneSource& scenes) {
    return RecolorImageJob(scenes, image, camera, index, options_, result, sink);
  });
}

ColoringSummary StoreColorizer::Finish(std::vector<ImageResult>* images,
                                       const CandidateLoader& load) {
  const auto t0 = std::chrono::steady_clock::now();
  const size_t num_images = images->size();
  LIMNER_CHECK(num_images < 65535, "at most 65534 images per session");
  ColoringSummary summary;
  summary.merge = options_.merge;
  summary.points = store_->point_count();
  summary.normals_ms = normals_ms_;
  size_t total = 0;
  for (const ImageResult& r : *images) {
    total += r.candidates;
    summary.images_ms += r.time_ms;
  }
  // Streams image i's candidates chunk by chunk and checks their number.
  auto for_each_chunk = [&](size_t i, const CandidateConsumer& consume) {
    if ((*images)[i].candidates == 0) return;
    size_t loaded = 0;
    load(i, finish_chunk_, [&](CandidateList* chunk) {
      LIMNER_CHECK(chunk->size() <= finish_chunk_,
                   "image " << i << ": a chunk of " << chunk->size() << " candidates");
      loaded += chunk->size();
      consume(chunk);
    });
    LIMNER_CHECK(loaded == (*images)[i].candidates,
                 "image " << i << " (" << (*images)[i].name << "): " << loaded
                          << " candidates loaded, its job reported " << (*images)[i].candidates);
  };

  // The image jobs' tiles are not needed again before the exposure pass;
  // dropping them now keeps them from adding to the candidate chunks.
  cache_->Clear();
  ReleaseFreedMemory();

  // Pass 1: the normalizers, in session order.
  NormalizerAccumulator normalizers(total);
  for (size_t i = 0; i < num_images; ++i)
    for_each_chunk(i, [&](CandidateList* chunk) { normalizers.Add(*chunk); });
  summary.normalizers = normalizers.Finish(options_.score);

  // Pass 2: scores, then one block per (tile, image), chunk by chunk (later
  // chunks join the blocks of earlier ones). The blocks can be rebuilt from
  // the spilled candidates until the final sync, so they are not synced one
  // by one. They are written through a cache that keeps no tile: each chunk
  // reads a tile once, and the shared cache's budget would come on top of
  // the chunk.
  candidates_->Clear();
  TileCache pass_cache(*store_, 0);
  CandidateStore blocks(*store_, &pass_cache);
  blocks.set_sync_each_write(false);
  for (size_t i = 0; i < num_images; ++i) {
    bool first = true;
    for_each_chunk(i, [&](CandidateList* chunk) {
      ScoreCandidateList(summary.normalizers, options_.score, chunk);
      blocks.WriteImageBlocks(static_cast<uint16_t>(i), *chunk, /*append=*/!first);
      first = false;
    });
  }
  candidates_->set_sync_each_write(false);

  // Exposure gains from the blocks, grouped per tile (a point's views all
  // live in its tile); thread-local pair statistics merged at the end.
  std::vector<uint32_t> tiles;
  for (const TileInfo& t : store_->tiles())
    if (!candidates_->ImagesOf(t.id).empty()) tiles.push_back(t.id);
  summary.gains.assign(num_images, 1.0f);
  if (options_.exposure.enabled && num_images >= 2) {
    ExposurePairs pairs(num_images, options_.exposure);
    std::mutex pairs_mutex;
    ParallelFor(
        tiles.size(), options_.threads,
        [&](size_t b, size_t e) {
          ExposurePairs local(num_images, options_.exposure);
          for (size_t k = b; k < e; ++k) {
            const auto tile = cache_->Get(tiles[k]);
            AddTileExposure(candidates_->ReadTileCandidates(tiles[k]), *tile, &local);
          }
          std::lock_guard<std::mutex> lock(pairs_mutex);
          pairs.Merge(std::move(local));
        },
        8);
    summary.gains = pairs.Solve();
  }

  // Merge every tile, then count what each image colored.
  CandidateMergeOptions merge;
  merge.mode = options_.merge;
  merge.gains = summary.gains;
  merge.threads = options_.threads;
  candidates_->Remerge(merge);
  std::vector<std::atomic<uint64_t>> colored_by(num_images);
  for (auto& c : colored_by) c = 0;
  ParallelFor(
      tiles.size(), options_.threads,
      [&](size_t b, size_t e) {
        std::vector<uint64_t> local(num_images, 0);
        for (size_t k = b; k < e; ++k)
          for (int32_t id : candidates_->ReadMerged(tiles[k]).image_id)
            if (id >= 0 && static_cast<size_t>(id) < num_images) ++local[id];
        for (size_t i = 0; i < num_images; ++i) colored_by[i] += local[i];
      },
      16);
  // One sync makes every block and color file durable before we report.
  const int dfd = ::open(store_->dir().c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::syncfs(dfd);
    ::close(dfd);
  }
  candidates_->set_sync_each_write(true);
  for (size_t i = 0; i < num_images; ++i) {
    (*images)[i].exposure_gain = summary.gains[i];
    (*images)[i].points_colored = colored_by[i];
    summary.colored += colored_by[i];
  }
  summary.merge_ms = MsSince(t0);
  return summary;
}

void StoreColorizer::WriteColoredPly(const std::string& path) const {
  const uint64_t n = store_->point_count();
  const std::string header = ColoredPlyHeader(n);
  const std::string tmp = UniqueTemporaryBeside(path);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  LIMNER_CHECK(fd >= 0, tmp << ": cannot create: " << std::strerror(errno));
  try {
    const uint64_t bytes = header.size() + n * kPlyRecord;
    LIMNER_CHECK(::ftruncate(fd, static_cast<off_t>(bytes)) == 0,
                 tmp << ": cannot size to " << bytes << " bytes: " << std::strerror(errno));
    PwriteAll(fd, header.data(), header.size(), 0, tmp);
    // Per tile: its points are ascending in source_index, so runs of
    // consecutive indices become one write each.
    ParallelFor(
        store_->tiles().size(), options_.threads,
        [&](size_t b, size_t e) {
          std::string run;
          for (size_t t = b; t < e; ++t) {
            const uint32_t id = static_cast<uint32_t>(t);
            const TileData tile = store_->ReadTile(id);  // not cached: read once
            const MergedTileColors m = candidates_->ReadMerged(id);
            LIMNER_CHECK(m.size() == tile.size(), "tile " << id << ": merged colors for "
                                                          << m.size() << " of " << tile.size()
                                                          << " points");
            for (size_t k = 0; k < tile.size();) {
              size_t end = k + 1;
              while (end < tile.size() && tile.source_index[end] == tile.source_index[end - 1] + 1)
                ++end;
              run.resize((end - k) * kPlyRecord);
              char* out = run.data();
              for (size_t i = k; i < end; ++i, out += kPlyRecord) {
                const Eigen::Vector3d p = tile.World(i);
                LIMNER_CHECK(p.allFinite(), path << ": point " << tile.source_index[i]
                                                 << " has a non-finite coordinate");
                std::memcpy(out, p.data(), 24);
                std::memcpy(out + 24, m.rgb[i].data(), 3);
                std::memcpy(out + 27, &tile.source_index[i], 4);
                std::memcpy(out + 31, &m.image_id[i], 4);
                std::memcpy(out + 35, &m.score[i], 4);
              }
              PwriteAll(fd, run.data(), run.size(),
                        header.size() + uint64_t{tile.source_index[k]} * kPlyRecord, tmp);
              k = end;
            }
          }
        },
        1);
    LIMNER_CHECK(::fsync(fd) == 0, tmp << ": fsync failed: " << std::strerror(errno));
    LIMNER_CHECK(::close(fd) == 0, tmp << ": close failed: " << std::strerror(errno));
  } catch (...) {
    ::close(fd);
    ::unlink(tmp.c_str());
    throw;
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    ::unlink(tmp.c_str());
    LIMNER_THROW("rename " << tmp << " -> " << path << ": " << ec.message());
  }
}

Provenance StoreColorizer::Lookup(uint32_t source_index) const {
  return candidates_->Lookup(source_index);
}

ColorizeResult ToReportResult(const std::vector<ImageResult>& images,
                              const ColoringSummary& summary) {
  ColorizeResult r;
  r.images = images;
  r.normalizers = summary.normalizers;
  r.merge = summary.merge;
  r.points = summary.points;
  r.merged.colored = summary.colored;
  r.normals_ms = summary.normals_ms;
  r.images_ms = summary.images_ms;
  r.merge_ms = summary.merge_ms;
  r.joint_ms = summary.joint_ms;
  return r;
}

}  // namespace limner::service

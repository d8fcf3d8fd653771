#include "storage/candidate_spill.h"

#include <algorithm>
#include <cstring>

#include "engine/pipeline/report.h"
#include "storage/errors.h"

namespace limner::storage {
namespace {

constexpr char kSpillMagicV1[8] = {'L', 'M', 'C', 'A', 'N', 'D', '1', '\0'};
constexpr char kSpillMagicV2[8] = {'L', 'M', 'C', 'A', 'N', 'D', '2', '\0'};
constexpr char kSpillEndMagic[8] = {'L', 'M', 'C', 'A', 'N', 'D', 'E', '\0'};
// Records a run's buffer holds: ~590 KB, so even a 16-strip image reads its
// spill with < 10 MB.
constexpr size_t kRunBuffer = 16384;

template <typename T>
void Put(std::ofstream& out, const T& v) {
  out.write(reinterpret_cast<const char*>(&v), sizeof(T));
}

template <typename T>
bool Get(std::ifstream& in, T* v) {
  in.read(reinterpret_cast<char*>(v), sizeof(T));
  return static_cast<bool>(in);
}

}  // namespace

CandidateSpillWriter::CandidateSpillWriter(const std::string& path) : path_(path), file_(path) {
  file_.stream().write(kSpillMagicV2, 8);
}

void CandidateSpillWriter::AddRun(const CandidateList& run) {
  file_.stream().write(reinterpret_cast<const char*>(run.data()),
                       static_cast<std::streamsize>(run.size() * sizeof(Candidate)));
  runs_.push_back(run.size());
  total_ += run.size();
}

CandidateSink CandidateSpillWriter::sink() {
  return [this](CandidateList* run) { AddRun(*run); };
}

void CandidateSpillWriter::Commit(const ImageResult& result) {
  if (result.candidates != total_)
    throw InternalError(path_ + ": the result counts " + std::to_string(result.candidates) +
                        " candidates, " + std::to_string(total_) + " were written");
  std::ofstream& out = file_.stream();
  const uint64_t footer = 8 + total_ * sizeof(Candidate);
  const std::string j = ImageResultToJson(result);
  Put(out, static_cast<uint32_t>(j.size()));
  out.write(j.data(), static_cast<std::streamsize>(j.size()));
  Put(out, static_cast<uint64_t>(runs_.size()));
  for (uint64_t n : runs_) Put(out, n);
  Put(out, footer);
  out.write(kSpillEndMagic, 8);
  file_.Commit();
}

struct CandidateSpillReader::Run {
  uint64_t offset = 0;     // file offset of the next record not yet buffered
  uint64_t remaining = 0;  // records not yet buffered
  CandidateList buffer;
  size_t next = 0;  // in buffer
};

CandidateSpillReader::CandidateSpillReader(const std::string& path)
    : path_(path), in_(path, std::ios::binary) {
  if (!in_) throw InternalError(path + ": missing candidates");
  char magic[8];
  in_.read(magic, 8);
  if (!in_) throw InternalError(path + ": not a candidate file");
  std::vector<uint64_t> counts;
  uint64_t records = 0;  // offset of the first record
  std::string j;
  if (std::memcmp(magic, kSpillMagicV1, 8) == 0) {
    uint32_t jn = 0;
    uint64_t n = 0;
    if (!Get(in_, &jn)) throw InternalError(path + ": truncated candidate file");
    j.assign(jn, '\0');
    in_.read(j.data(), jn);
    if (!Get(in_, &n)) throw InternalError(path + ": truncated candidate file");
    records = 12 + uint64_t{jn} + 8;
    counts.push_back(n);
  } else if (std::memcmp(magic, kSpillMagicV2, 8) == 0) {
    in_.seekg(-16, std::ios::end);
    uint64_t footer = 0;
    char end[8];
    if (!Get(in_, &footer) || !in_.read(end, 8) || std::memcmp(end, kSpillEndMagic, 8) != 0)
      throw InternalError(path + ": truncated candidate file");
    in_.seekg(static_cast<std::streamoff>(footer));
    uint32_t jn = 0;
    uint64_t num_runs = 0;
    if (!Get(in_, &jn)) throw InternalError(path + ": truncated candidate file");
    j.assign(jn, '\0');
    in_.read(j.data(), jn);
    if (!Get(in_, &num_runs) || num_runs > (uint64_t{1} << 24))
      throw InternalError(path + ": truncated candidate file");
    counts.resize(num_runs);
    for (uint64_t& n : counts)
      if (!Get(in_, &n)) throw InternalError(path + ": truncated candidate file");
    records = 8;
    uint64_t sum = 0;
    for (uint64_t n : counts) sum += n;
    if (records + sum * sizeof(Candidate) != footer)
      throw InternalError(path + ": inconsistent candidate file");
  } else {
    throw InternalError(path + ": not a candidate file");
  }
  if (!in_) throw InternalError(path + ": truncated candidate file");
  result_ = ImageResultFromJson(j, path);
  uint64_t offset = records;
  for (uint64_t n : counts) {
    auto run = std::make_unique<Run>();
    run->offset = offset;
    run->remaining = n;
    offset += n * sizeof(Candidate);
    total_ += n;
    if (n > 0) runs_.push_back(std::move(run));
  }
}

CandidateSpillReader::~CandidateSpillReader() = default;

bool CandidateSpillReader::Refill(Run* run) {
  if (run->next < run->buffer.size()) return true;
  if (run->remaining == 0) return false;
  const size_t n = static_cast<size_t>(std::min<uint64_t>(run->remaining, kRunBuffer));
  run->buffer.resize(n);
  run->next = 0;
  in_.clear();
  in_.seekg(static_cast<std::streamoff>(run->offset));
  in_.read(reinterpret_cast<char*>(run->buffer.data()),
           static_cast<std::streamsize>(n * sizeof(Candidate)));
  if (!in_) throw InternalError(path_ + ": truncated candidate file");
  run->offset += n * sizeof(Candidate);
  run->remaining -= n;
  return true;
}

bool CandidateSpillReader::ReadChunk(size_t max_candidates, CandidateList* chunk) {
  chunk->clear();
  const size_t want = static_cast<size_t>(std::min<uint64_t>(max_candidates, total_ - delivered_));
  if (want == 0) return false;
  chunk->reserve(want);
  if (runs_.size() == 1) {
    // One run (every map under max_scene_points): straight copies.
    Run* run = runs_[0].get();
    while (chunk->size() < want && Refill(run)) {
      const size_t take = std::min(want - chunk->size(), run->buffer.size() - run->next);
      chunk->insert(chunk->end(), run->buffer.begin() + static_cast<std::ptrdiff_t>(run->next),
                    run->buffer.begin() + static_cast<std::ptrdiff_t>(run->next + take));
      run->next += take;
    }
  } else {
    // k-way merge by point, ties to the earlier run: the stable sort of the
    // runs' concatenation (SortCandidateRuns). Few runs (strips): a scan.
    while (chunk->size() < want) {
      Run* best = nullptr;
      for (auto& run : runs_)
        if (Refill(run.get()) &&
            (best == nullptr || run->buffer[run->next].point < best->buffer[best->next].point))
          best = run.get();
      if (best == nullptr) break;
      chunk->push_back(best->buffer[best->next++]);
    }
  }
  if (chunk->size() != want) throw InternalError(path_ + ": truncated candidate file");
  delivered_ += chunk->size();
  return true;
}

void CandidateSpillReader::ReadAll(CandidateList* candidates) {
  candidates->clear();
  candidates->reserve(static_cast<size_t>(total_ - delivered_));
  CandidateList chunk;
  while (ReadChunk(1 << 20, &chunk))
    candidates->insert(candidates->end(), chunk.begin(), chunk.end());
}

void WriteCandidateSpill(const std::string& path, const ImageResult& result,
                         const CandidateList& candidates) {
  CandidateSpillWriter writer(path);
  writer.AddRun(candidates);
  writer.Commit(result);
}

void ReadCandidateSpill(const std::string& path, ImageResult* result, CandidateList* candidates) {
  CandidateSpillReader reader(path);
  *result = reader.result();
  if (candidates != nullptr) reader.ReadAll(candidates);
}

}  // namespace limner::storage

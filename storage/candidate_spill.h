// One image job's outcome on disk between its job and the session's merge:
// the ImageResult (as report JSON, poses exact) and its unscored candidates.
// Used by the daemon (runs/N/img-K.cand) and by `limner colorize` (its resume
// files DIR/runs/<key>/img-K.cand). Written atomically (temporary, fsync,
// rename), so a file that exists is complete.
//
// Layout v2 (written): "LMCAND2\0", the candidate records of every run one
// after another (36-byte engine Candidate records, host order), then the
// footer: uint32 json length, json, uint64 number of runs, one uint64 count
// per run, then uint64 footer offset and "LMCANDE\0". The footer comes last
// so a job can write its candidates while it produces them (the result is
// known only at the end). The candidate list is the runs' k-way merge by
// point (ties to the earlier run): RunImageJob's order (SortCandidateRuns).
// Layout v1 (still read, e.g. a daemon's runs from before): "LMCAND1\0",
// uint32 json length, json, uint64 count, the records (one run).
#pragma once

#include <cstdint>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "engine/color/candidate.h"
#include "engine/io/atomic_file.h"
#include "engine/pipeline/pipeline.h"

namespace limner::storage {

// Streams one job's candidates to a spill file: AddRun as they come (e.g.
// through sink()), Commit with the result once the job is done. Without
// Commit nothing appears at `path`.
class CandidateSpillWriter {
 public:
  explicit CandidateSpillWriter(const std::string& path);
  CandidateSpillWriter(const CandidateSpillWriter&) = delete;
  CandidateSpillWriter& operator=(const CandidateSpillWriter&) = delete;

  // One run, sorted by point (CandidateSink's contract).
  void AddRun(const CandidateList& run);
  // AddRun as RunImageJob's / StoreColorizer::RunImage's sink.
  CandidateSink sink();
  uint64_t size() const { return total_; }
  // Throws InternalError when result.candidates is not the number added.
  void Commit(const ImageResult& result);

 private:
  std::string path_;
  AtomicFile file_;
  std::vector<uint64_t> runs_;
  uint64_t total_ = 0;
};

// Reads a spill file's result at once and its candidates in chunks, in the
// list's order, holding only a small buffer per run.
class CandidateSpillReader {
 public:
  // Throws InternalError naming the file when it is missing, not a spill
  // file or truncated.
  explicit CandidateSpillReader(const std::string& path);
  ~CandidateSpillReader();
  CandidateSpillReader(const CandidateSpillReader&) = delete;
  CandidateSpillReader& operator=(const CandidateSpillReader&) = delete;

  const ImageResult& result() const { return result_; }
  uint64_t size() const { return total_; }
  // Replaces *chunk with the next up to max_candidates candidates; false
  // (and an empty chunk) when all were read.
  bool ReadChunk(size_t max_candidates, CandidateList* chunk);
  // Every remaining candidate.
  void ReadAll(CandidateList* candidates);

 private:
  struct Run;
  bool Refill(Run* run);

  std::string path_;
  std::ifstream in_;
  ImageResult result_;
  uint64_t total_ = 0, delivered_ = 0;
  std::vector<std::unique_ptr<Run>> runs_;
};

// One run; the convenience form of CandidateSpillWriter.
void WriteCandidateSpill(const std::string& path, const ImageResult& result,
                         const CandidateList& candidates);

// Throws InternalError (storage/errors.h) naming the file when it is
// missing, not a spill file or truncated. candidates may be null: only the
// result is read.
void ReadCandidateSpill(const std::string& path, ImageResult* result, CandidateList* candidates);

}  // namespace limner::storage

// One image job's outcome on disk between its job and the session's merge:
// the ImageResult (as report JSON, poses exact) and its unscored candidates.
// Used by the daemon (runs/N/img-K.cand) and by `limner colorize` (its resume
// files DIR/runs/<key>/img-K.cand). Written atomically (temporary, fsync,
// rename), so a file that exists is complete.
//
// Layout: "LMCAND1\0", uint32 json length, json, uint64 count, count engine
// Candidate records (36 bytes, host order).
#pragma once

#include <string>

#include "engine/candidate.h"
#include "engine/pipeline.h"

namespace limner::storage {

void WriteCandidateSpill(const std::string& path, const ImageResult& result,
                         const CandidateList& candidates);

// Throws InternalError (storage/errors.h) naming the file when it is
// missing, not a spill file or truncated. candidates may be null: only the
// result is read.
void ReadCandidateSpill(const std::string& path, ImageResult* result, CandidateList* candidates);

}  // namespace limner::storage

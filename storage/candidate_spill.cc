#include "storage/candidate_spill.h"

#include <cstring>
#include <fstream>

#include "engine/core/atomic_file.h"
#include "engine/report.h"
#include "storage/errors.h"

namespace limner::storage {
namespace {

constexpr char kSpillMagic[8] = {'L', 'M', 'C', 'A', 'N', 'D', '1', '\0'};

}  // namespace

void WriteCandidateSpill(const std::string& path, const ImageResult& result,
                         const CandidateList& candidates) {
  AtomicFile file(path);
  std::ofstream& out = file.stream();
  const std::string j = ImageResultToJson(result);
  const uint32_t jn = static_cast<uint32_t>(j.size());
  const uint64_t n = candidates.size();
  out.write(kSpillMagic, 8);
  out.write(reinterpret_cast<const char*>(&jn), 4);
  out.write(j.data(), jn);
  out.write(reinterpret_cast<const char*>(&n), 8);
  out.write(reinterpret_cast<const char*>(candidates.data()),
            static_cast<std::streamsize>(n * sizeof(Candidate)));
  file.Commit();
}

void ReadCandidateSpill(const std::string& path, ImageResult* result, CandidateList* candidates) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InternalError(path + ": missing candidates");
  char magic[8];
  uint32_t jn = 0;
  uint64_t n = 0;
  in.read(magic, 8);
  in.read(reinterpret_cast<char*>(&jn), 4);
  if (!in || std::memcmp(magic, kSpillMagic, 8) != 0)
    throw InternalError(path + ": not a candidate file");
  std::string j(jn, '\0');
  in.read(j.data(), jn);
  in.read(reinterpret_cast<char*>(&n), 8);
  if (!in) throw InternalError(path + ": truncated candidate file");
  *result = ImageResultFromJson(j, path);
  if (candidates == nullptr) return;
  candidates->resize(n);
  in.read(reinterpret_cast<char*>(candidates->data()),
          static_cast<std::streamsize>(n * sizeof(Candidate)));
  if (!in) throw InternalError(path + ": truncated candidate file");
}

}  // namespace limner::storage

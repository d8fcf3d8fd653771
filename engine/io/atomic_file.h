// Writes go to a temporary file beside the target and are renamed into place
// only on Commit(), so a failed or killed run never leaves a half file.
#pragma once

#include <fstream>
#include <string>

namespace limner {

class AtomicFile {
 public:
  explicit AtomicFile(const std::string& path);
  ~AtomicFile();  // removes the temporary file unless committed
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  std::ofstream& stream() { return out_; }
  // Flushes, fsyncs and renames; throws limner::Error on any I/O failure.
  void Commit();

 private:
  std::string path_;
  std::string tmp_path_;
  std::ofstream out_;
  bool committed_ = false;
};

// A new empty file "PATH.tmp.XXXXXX" beside `path`, unique among all
// writers (mkstemp); throws limner::Error naming path when it cannot be made.
std::string UniqueTemporaryBeside(const std::string& path);

// Convenience: the whole content at once.
void WriteFileAtomically(const std::string& path, const std::string& content);

// A temporary beside the target, renamed into place without its own fsync:
// readers never see half a file; stages that write many files make them
// durable with one filesystem sync at their end.
void WriteFileRenamed(const std::string& path, const std::string& content);

}  // namespace limner

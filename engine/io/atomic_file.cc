#include "engine/io/atomic_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "engine/core/check.h"

namespace limner {

namespace {

// The process's umask, read without changing it (umask(2) would, for every
// thread at once); 022 where /proc does not say.
mode_t CurrentUmask() {
  std::ifstream status("/proc/self/status");
  std::string key;
  while (status >> key) {
    if (key == "Umask:") {
      unsigned mask = 022;
      status >> std::oct >> mask;
      return static_cast<mode_t>(mask);
    }
    status.ignore(1 << 12, '\n');
  }
  return 022;
}

}  // namespace

std::string UniqueTemporaryBeside(const std::string& path) {
  // mkstemp: a name no other thread or process writing the same target has
  // (a name of the pid alone is shared by every thread of the process).
  std::string name = path + ".tmp.XXXXXX";
  const int fd = ::mkstemp(name.data());
  LIMNER_CHECK(fd >= 0,
               "cannot create a temporary file beside '" << path << "': " << std::strerror(errno));
  // mkstemp makes it 0600; the renamed file gets the mode any new file gets.
  static const mode_t kMode = 0666 & ~CurrentUmask();
  ::fchmod(fd, kMode);
  ::close(fd);
  return name;
}

AtomicFile::AtomicFile(const std::string& path)
    : path_(path), tmp_path_(UniqueTemporaryBeside(path)) {
  out_.open(tmp_path_, std::ios::binary | std::ios::trunc);
  LIMNER_CHECK(out_.good(),
               "cannot open '" << tmp_path_ << "' for writing: " << std::strerror(errno));
}

AtomicFile::~AtomicFile() {
  if (!committed_) {
    out_.close();
    std::remove(tmp_path_.c_str());
  }
}

void AtomicFile::Commit() {
  out_.flush();
  LIMNER_CHECK(out_.good(), "write to '" << tmp_path_ << "' failed (disk full?)");
  out_.close();
  const int fd = ::open(tmp_path_.c_str(), O_RDONLY);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
  LIMNER_CHECK(
      std::rename(tmp_path_.c_str(), path_.c_str()) == 0,
      "cannot rename '" << tmp_path_ << "' to '" << path_ << "': " << std::strerror(errno));
  committed_ = true;
}

void WriteFileAtomically(const std::string& path, const std::string& content) {
  AtomicFile file(path);
  file.stream().write(content.data(), static_cast<std::streamsize>(content.size()));
  file.Commit();
}

void WriteFileRenamed(const std::string& path, const std::string& content) {
  const std::string tmp = UniqueTemporaryBeside(path);
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out.write(content.data(), static_cast<std::streamsize>(content.size()));
    out.close();
    LIMNER_CHECK(out, tmp << ": write failed");
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  LIMNER_CHECK(!ec, "rename " << tmp << " -> " << path << ": " << ec.message());
}

}  // namespace limner

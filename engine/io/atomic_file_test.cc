#include "engine/io/atomic_file.h"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

#include "tests/support/temp_dir.h"

namespace limner {
namespace {

std::string Read(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

// Threads of one process writing the same target (the daemon's first
// exports of a format) each get their own temporary: every commit succeeds
// and the file is one writer's content whole, never a mix.
TEST(AtomicFile, ConcurrentWritersOfOneTargetDoNotShareATemporary) {
  limner::testing::TempDir dir;
  const std::string path = dir.path() + "/colored.pcd";
  std::vector<std::thread> writers;
  std::vector<std::string> errors(8);
  for (int w = 0; w < 8; ++w)
    writers.emplace_back([&, w] {
      try {
        AtomicFile file(path);
        const std::string line(1000, static_cast<char>('a' + w));
        for (int k = 0; k < 200; ++k) file.stream() << line;
        file.Commit();
      } catch (const std::exception& e) {
        errors[w] = e.what();
      }
    });
  for (auto& t : writers) t.join();
  for (const std::string& e : errors) EXPECT_EQ(e, "");
  const std::string content = Read(path);
  ASSERT_EQ(content.size(), 200000u);
  EXPECT_EQ(content.find_first_not_of(content[0]), std::string::npos);
  size_t files = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir.path())) files += !e.is_directory();
  EXPECT_EQ(files, 1u) << "temporaries left behind";
}

// A committed file has the mode any new file gets (mkstemp's 0600 would
// hide exports and reports from the other users of a shared data dir).
TEST(AtomicFile, CommittedFileHasTheUsualMode) {
  limner::testing::TempDir dir;
  WriteFileAtomically(dir.path() + "/report.json", "{}");
  const mode_t mask = ::umask(0);
  ::umask(mask);
  struct stat st {};
  ASSERT_EQ(::stat((dir.path() + "/report.json").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0666u & ~mask);
}

TEST(AtomicFile, AnUncommittedFileLeavesNothing) {
  limner::testing::TempDir dir;
  const std::string path = dir.path() + "/report.json";
  {
    AtomicFile file(path);
    file.stream() << "half";
  }
  EXPECT_FALSE(std::filesystem::exists(path));
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
}

}  // namespace
}  // namespace limner

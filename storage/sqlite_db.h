// A small RAII layer over SQLite in the style of COLMAP's database code:
// every result code that is not success becomes a limner::Error naming the
// SQL and the database file; statements reset themselves after use;
// transactions roll back unless committed whole.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>

struct sqlite3;
struct sqlite3_stmt;

namespace limner::storage {

class Database;

class Statement {
 public:
  Statement(Database& db, const std::string& sql);
  ~Statement();
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  // Binds are 1-based, as in SQLite.
  Statement& Bind(int index, int64_t value);
  Statement& Bind(int index, double value);
  Statement& Bind(int index, const std::string& value);
  Statement& BindNull(int index);
  // True while a row is available; false when done.
  bool Step();
  // Runs to completion (for statements without result rows).
  void Run();
  int64_t ColumnInt(int column) const;
  double ColumnDouble(int column) const;
  std::string ColumnText(int column) const;
  bool ColumnIsNull(int column) const;
  void Reset();

 private:
  Database& db_;
  std::string sql_;
  sqlite3_stmt* stmt_ = nullptr;
};

class Database {
 public:
  // Opens (creates) the file with WAL, synchronous=NORMAL and a busy timeout.
  explicit Database(const std::string& path);
  ~Database();
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;

  void Execute(const std::string& sql);
  int64_t Changes() const;
  const std::string& path() const { return path_; }
  sqlite3* handle() { return db_; }
  // One connection is shared by the daemon's threads; callers hold this
  // while they use it (SQLite serializes writers anyway).
  std::recursive_mutex& mutex() { return mutex_; }
  [[noreturn]] void Fail(int rc, const std::string& what) const;

 private:
  std::string path_;
  sqlite3* db_ = nullptr;
  std::recursive_mutex mutex_;
};

// BEGIN IMMEDIATE: takes the write lock up front, so busy_timeout applies
// (a deferred transaction upgrading to a write can fail with SQLITE_BUSY).
class Transaction {
 public:
  explicit Transaction(Database& db);
  ~Transaction();  // rolls back unless committed
  void Commit();

 private:
  Database& db_;
  std::lock_guard<std::recursive_mutex> lock_;
  bool done_ = false;
};

}  // namespace limner::storage

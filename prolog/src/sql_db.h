// sql::Db: the few SQL operations the history store needs (internal, not
// installed), so one HistoryStore (history_store.cpp) and one set of read
// predicates (history_read.cpp) serve both backends:
//   - SQLite, a file <dir>/scenekb.db (sql_sqlite.cpp; the default), and
//   - PostgreSQL, a database shared by a fleet of robots
//     (postgres/sql_postgres.cpp, built with SCENEKB_POSTGRES).
//
// Portable SQL: the callers write SQLite syntax with numbered parameters
// ?1, ?2, ... and three robot tokens, which Db::Sql() rewrites per backend:
//   @R  a condition on the robot column  (SQLite: 1; PostgreSQL: robot = 'name')
//   @C  the robot column of an INSERT     (SQLite: nothing; PostgreSQL: "robot, ")
//   @V  its value                         (SQLite: nothing; PostgreSQL: "'name', ")
// so one SQLite file holds one robot's history and one PostgreSQL database
// many (README "History store").
//
// Thread-safety: a Db and its statements are used by one thread at a time.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

#include "scenekb/status.h"

namespace scenekb::prolog::sql {

class Stmt {
 public:
  virtual ~Stmt() = default;
  // Binds parameter ?i (1-based); kept until rebound.
  virtual void Bind(int i, int64_t v) = 0;
  virtual void Bind(int i, double v) = 0;
  virtual void Bind(int i, std::string_view v) = 0;
  virtual void BindNull(int i) = 0;
  // Runs the statement on the first call after Reset() and moves to the
  // next row: true while there is one; false at the end or on an error
  // (failed() tells which).
  virtual bool Next() = 0;
  virtual bool failed() const = 0;
  // Ready to run again with the same or new bindings.
  virtual void Reset() = 0;
  // Columns of the current row (0-based).
  virtual bool IsNull(int c) const = 0;
  virtual int64_t Int(int c) const = 0;
  virtual double Double(int c) const = 0;
  virtual std::string_view Text(int c) const = 0;
  // Rows changed by the last run of an INSERT, UPDATE or DELETE.
  virtual int64_t Changes() const = 0;

  // Runs a statement whose rows are not needed; true when it succeeded.
  bool Run() {
    Next();
    bool ok = !failed();
    Reset();
    return ok;
  }
};

class Db {
 public:
  virtual ~Db() = default;
  // The portable SQL (see above) in this backend's dialect.
  virtual std::string Sql(std::string_view portable) const = 0;
  // Prepares Sql(portable); null on an error (Error() says which).
  virtual std::unique_ptr<Stmt> Prepare(std::string_view portable) = 0;
  // Runs one or more statements without parameters or rows.
  virtual Status Exec(std::string_view portable) = 0;
  // A write transaction, committed durably (fsync) or not.
  virtual Status SetDurable(bool durable) = 0;
  virtual Status Begin() = 0;
  virtual bool InTransaction() = 0;
  // The last error as a Status naming the store and `what`: kCorrupt for a
  // damaged database, kResourceExhausted for a full disk, else kIoError.
  virtual Status Error(const std::string& what) = 0;
  // The store as shown in messages (a path, or the PostgreSQL URL without
  // its password).
  virtual const std::string& name() const = 0;

  // Runs a one-row, one-column integer query; -1 for NULL or no row;
  // false on an error.
  bool QueryInt(std::string_view portable, int64_t* out);
};

// True when `location` names a PostgreSQL database (postgresql:// or
// postgres:// URL, or a libpq "key=value" conninfo) rather than a folder.
bool IsPostgresLocation(const std::string& location);

// A read-only connection to a history store: an SQLite file, or (postgres)
// a PostgreSQL database seen as robot `robot`. Error Status names it.
Result<std::unique_ptr<Db>> OpenReader(const std::string& location, const std::string& robot,
                                       bool postgres);

// The writable history of one robot, its schema created when the store is
// new. A store that cannot be opened, is damaged or is not ours gives an
// error naming it and nothing on disk is changed (for SQLite, recover moves
// a damaged file aside to scenekb.db.corrupt-<time>, said in *warning).
Result<std::unique_ptr<Db>> OpenSqliteHistory(const std::string& path, bool recover,
                                              std::string* warning);
Result<std::unique_ptr<Db>> OpenPostgresHistory(const std::string& location,
                                                const std::string& robot);
Result<std::unique_ptr<Db>> OpenSqliteReader(const std::string& path);
Result<std::unique_ptr<Db>> OpenPostgresReader(const std::string& location,
                                               const std::string& robot);

// The canonical text of a number in the store (shortest round trip).
std::string DoubleText(double v);

}  // namespace scenekb::prolog::sql

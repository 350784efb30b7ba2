// HistoryStore: the KB's persistent history (internal, not installed), an
// SQLite database <dir>/scenekb.db by default, or one robot's share of a
// PostgreSQL database that a fleet shares (--history URL, --robot NAME).
// It replaces the hand-written journal (journal.h), which is only read to
// migrate it once. The logic is written once over sql::Db (sql_db.h).
//
// The schema lives with each backend (kSchema in sql_sqlite.cpp and
// postgres/sql_postgres.cpp, documented in README "History store") with a
// version number (SQLite: PRAGMA user_version; PostgreSQL: scenekb_meta)
// and a mark of ownership (the application id 'SKDB'; scenekb_meta), so a
// database that is not ours is refused, never overwritten. The committing
// thread writes through this object's connection; the server's engines
// read through their own read-only connections (history_read.cpp).
//
// One SQLite transaction per committed step. Durability follows
// fsync_every_steps: the WAL is fsynced (synchronous=FULL) on every Nth step
// and on every execution record; the other steps are committed with
// synchronous=NORMAL, which survives a crash of the process (kill -9) but
// not of the machine.
//
// Thread-safety: all methods lock an internal mutex.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "scenekb/fact_set.h"
#include "scenekb/status.h"
#include "sql_db.h"

namespace scenekb::prolog {

// Canonical text of a fact as stored (exact: floats in their shortest
// round-trip form, always with a '.' or exponent), and its 64-bit key
// (FNV-1a of the text), indexed for ground lookups.
std::string FactText(const perception::Fact& f);
int64_t FactKey(const std::string& text);

class HistoryStore {
 public:
  static constexpr int kSchemaVersion = 1;
  static constexpr int32_t kApplicationId = 0x534B4442;  // 'SKDB'
  static constexpr int64_t kCheckpointEvery = 1024;      // = scene.pl cp_bucket_size

  struct Options {
    std::string dir;
    int fsync_every_steps = 1;
    // A database that is damaged (not one that is not ours) is moved aside
    // to scenekb.db.corrupt-<unix time> and a new one started; a journal to
    // migrate with a corrupt record keeps its valid prefix.
    bool recover = false;
    // A PostgreSQL database (URL or libpq conninfo; "" = SQLite in dir) and
    // the robot whose history this is (required with it).
    std::string postgres;
    std::string robot;
  };

  // Opens or creates <dir>/scenekb.db (or the PostgreSQL schema). Fails with a message naming the file
  // (kCorrupt: damaged or not a scenekb database; kIoError: cannot open)
  // and changes nothing on disk in that case. *warning is set when
  // something was recovered or set aside.
  static Result<std::unique_ptr<HistoryStore>> Open(const Options& options, std::string* warning);
  ~HistoryStore();

  // The store as named in messages, and the location readers open.
  const std::string& path() const { return path_; }
  const std::string& read_location() const { return read_location_; }
  bool postgres() const { return !options_.postgres.empty(); }
  std::string journal_path() const { return options_.dir + "/scenekb.journal"; }

  // Everything a KB needs to resume, without replaying: the current
  // beliefs, and the recent window (steps > boundary).
  struct OpenInterval {
    int64_t id;
    std::string fact;
    int64_t from;
  };
  struct ClosedInterval {
    std::string fact;
    int64_t from, to, until;
  };
  struct Resume {
    int64_t now = -1;
    int64_t last_checkpoint = -1;
    std::vector<OpenInterval> open;                            // in opening order
    std::vector<ClosedInterval> closed;                        // until > boundary, in closing order
    std::vector<std::pair<int64_t, double>> stamps;            // step > boundary
    std::vector<std::pair<int64_t, std::string>> checkpoints;  // step >= boundary
    // Execution records: those with ids > exec_boundary (the last one of a
    // step =< boundary; 0 = all), as executed(A,T,O) texts; the older ones
    // stay in the store ('$kb_db_executed'/4).
    int64_t exec_boundary = 0;
    std::vector<std::string> executions;
  };
  Status Load(int64_t boundary, Resume* out);
  int64_t LastStep();

  // The commit of one step: `added` opens intervals, `removed` closes the
  // open intervals whose ids are in *open_ids (which is updated);
  // `checkpoint` (the sorted state after the step, as Prolog list text) is
  // stored when non-empty. Within a batch (BeginBatch) the step joins the
  // batch's transaction. On failure nothing of the step is stored
  // (*open_ids unchanged).
  Status AppendStep(int64_t step, int64_t prev_step, double stamp_s,
                    const std::vector<perception::Fact>& added,
                    const std::vector<perception::Fact>& removed, const std::string& checkpoint,
                    std::map<perception::Fact, int64_t>* open_ids);
  // Removes step `step` again (the KB could not apply it): its stamp, the
  // intervals it opened, and reopens those it closed (ids into *open_ids).
  Status UndoStep(int64_t step, const std::vector<perception::Fact>& added,
                  const std::vector<perception::Fact>& removed,
                  std::map<perception::Fact, int64_t>* open_ids);
  // An execution record (always synced). action_text is canonical text.
  Status AppendExecuted(const std::string& action_text, int64_t step, const std::string& outcome);

  // Many steps in one transaction (migration, bulk generation).
  Status BeginBatch();
  Status EndBatch();
  Status AbortBatch();  // rolls the whole batch back

  // Retention: forgets the steps before a cut, which is the latest
  // checkpoint at least keep_steps before `now` or keep_seconds before
  // now_stamp (whichever is set; <= 0 = unset): their stamps, the intervals
  // that stopped by the cut and older checkpoints. Returns the number of
  // intervals dropped.
  Result<int64_t> ApplyRetention(int64_t keep_steps, double keep_seconds, int64_t now,
                                 double now_stamp);

 private:
  HistoryStore() = default;
  Status Prepare();
  Status Begin(bool sync);  // BEGIN, committed durably or not
  Status CommitStep();      // COMMIT (ROLLBACK if it fails)
  void Rollback();

  std::mutex mu_;
  Options options_;
  std::string path_, read_location_;
  std::unique_ptr<sql::Db> db_;
  bool in_batch_ = false;
  int unsynced_ = 0;
  bool synchronous_full_ = false;
  struct Statements {
    std::unique_ptr<sql::Stmt> ins_step, ins_interval, close_interval, ins_checkpoint, ins_exec,
        del_step, del_opened, reopen, del_checkpoint, closed_by;
  } st_;
};

}  // namespace scenekb::prolog

// Journal: the KB's former append-only persistence file (internal, not
// installed). Superseded by the history store (history_store.h): only read
// to migrate an old data directory, and by tests that write old journals.
//
// File <dir>/scenekb.journal = header "SCENEKBJ1\n" then records
//   u32 payload_length, u32 crc32(payload), payload
// payload 'S' step: i64 step, f64 stamp, u32 n, n facts added, u32 m, m facts
//                   removed (the step's diff);
//         'E' executed: u32 len, the executed(A,T,O) term as canonical text.
// fact: u16 name length, name, u8 arity, per argument u8 tag 'a' (u32 length,
// bytes) | 'i' (i64) | 'f' (f64). Little-endian (host order; x86/arm).
//
// A crash can leave only a partial last record: Replay() stops before it,
// truncates it away and the KB continues appending. A record with a bad
// checksum or malformed content is corruption: Replay() reports kCorrupt
// with the byte offset and leaves the file untouched.
//
// Thread-safety: all methods lock an internal mutex.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "scenekb/fact_set.h"
#include "scenekb/status.h"

namespace scenekb::prolog {

struct JournalRecord {
  enum class Kind { kStep, kExecuted };
  Kind kind = Kind::kStep;
  int64_t step = 0;
  double stamp_s = 0.0;
  std::vector<perception::Fact> added;
  std::vector<perception::Fact> removed;
  std::string executed_text;
};

class Journal {
 public:
  static Result<std::unique_ptr<Journal>> Open(const std::string& dir, int fsync_every_steps);
  ~Journal();

  // Calls `apply` for every whole record in file order. Stops at the first
  // failing apply (returning its status). A partial last record is cut off
  // (*warning says how many bytes at which offset).
  // On a corrupt record: kCorrupt (file untouched), or with `recover` the
  // rest of the file is moved to <path>.corrupt-<offset>, the journal
  // truncated there, Ok returned and *warning set.
  Status Replay(const std::function<Status(const JournalRecord&)>& apply, bool recover,
                std::string* warning);

  // Appends a step; returns the file size before it (for TruncateTo).
  Result<uint64_t> AppendStep(int64_t step, double stamp_s,
                              const std::vector<perception::Fact>& added,
                              const std::vector<perception::Fact>& removed);
  Status AppendExecuted(const std::string& text);
  // Drops everything after `size` (undo of a step the KB failed to apply).
  void TruncateTo(uint64_t size);
  Status Sync();

  const std::string& path() const { return path_; }

  // Encoding, exposed for tests.
  static std::string EncodeStep(int64_t step, double stamp_s,
                                const std::vector<perception::Fact>& added,
                                const std::vector<perception::Fact>& removed);

 private:
  Journal() = default;
  Status AppendRecord(const std::string& payload, bool counts_as_step);

  std::mutex mu_;
  std::string path_;
  int fd_ = -1;
  uint64_t size_ = 0;
  int fsync_every_ = 1;
  int unsynced_ = 0;
};

}  // namespace scenekb::prolog

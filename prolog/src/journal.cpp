#include "journal.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include <fmt/format.h>

#include "scenekb/bytes.h"

namespace scenekb::prolog {

namespace {

using perception::Atom;
using perception::Fact;
using perception::Value;

constexpr char kHeader[] = "SCENEKBJ1\n";
constexpr size_t kHeaderSize = sizeof(kHeader) - 1;
constexpr uint32_t kMaxPayload = 1u << 30;

uint32_t Crc32(const char* data, size_t n) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  uint32_t c = 0xFFFFFFFFu;
  for (size_t i = 0; i < n; ++i) {
    c = table[(c ^ static_cast<unsigned char>(data[i])) & 0xFF] ^ (c >> 8);
  }
  return c ^ 0xFFFFFFFFu;
}

template <typename T>
void Put(std::string* out, T v) {
  out->append(reinterpret_cast<const char*>(&v), sizeof v);
}

void PutFact(std::string* out, const Fact& f) {
  Put<uint16_t>(out, static_cast<uint16_t>(f.name.size()));
  out->append(f.name);
  Put<uint8_t>(out, static_cast<uint8_t>(f.args.size()));
  for (const Value& v : f.args) {
    if (const auto* a = std::get_if<Atom>(&v)) {
      out->push_back('a');
      Put<uint32_t>(out, static_cast<uint32_t>(a->name.size()));
      out->append(a->name);
    } else if (const auto* i = std::get_if<int64_t>(&v)) {
      out->push_back('i');
      Put<int64_t>(out, *i);
    } else {
      out->push_back('f');
      Put<double>(out, std::get<double>(v));
    }
  }
}

// Bounds-checked reader over one payload, with the facts' encoding.
class Reader : public ByteReader {
 public:
  using ByteReader::ByteReader;
  bool GetFact(Fact* f) {
    uint16_t nl;
    uint8_t arity;
    if (!Get(&nl) || !GetBytes(nl, &f->name) || !Get(&arity)) return false;
    f->args.clear();
    for (int i = 0; i < arity; ++i) {
      char tag;
      if (!Get(&tag)) return false;
      if (tag == 'a') {
        uint32_t len;
        Atom a;
        if (!Get(&len) || !GetBytes(len, &a.name)) return false;
        f->args.emplace_back(std::move(a));
      } else if (tag == 'i') {
        int64_t v;
        if (!Get(&v)) return false;
        f->args.emplace_back(v);
      } else if (tag == 'f') {
        double v;
        if (!Get(&v)) return false;
        f->args.emplace_back(v);
      } else {
        return false;
      }
    }
    return true;
  }
  bool GetFacts(std::vector<Fact>* out) {
    uint32_t n;
    if (!Get(&n)) return false;
    if (n > remaining()) return false;  // each fact takes >= 1 byte
    out->resize(n);
    for (auto& f : *out) {
      if (!GetFact(&f)) return false;
    }
    return true;
  }
};

Status Errno(const std::string& what) {
  return Status::IoError(fmt::format("{}: {}", what, std::strerror(errno)));
}

bool WriteAll(int fd, const char* p, size_t n) {
  while (n > 0) {
    ssize_t w = ::write(fd, p, n);
    if (w < 0) {
      if (errno == EINTR) continue;
      return false;
    }
    p += w;
    n -= static_cast<size_t>(w);
  }
  return true;
}

}  // namespace

Result<std::unique_ptr<Journal>> Journal::Open(const std::string& dir, int fsync_every_steps) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return Status::IoError(fmt::format("journal dir {}: {}", dir, ec.message()));
  std::unique_ptr<Journal> j(new Journal());
  j->path_ = dir + "/scenekb.journal";
  j->fsync_every_ = fsync_every_steps < 1 ? 1 : fsync_every_steps;
  j->fd_ = ::open(j->path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (j->fd_ < 0) return Errno("open " + j->path_);
  struct stat st;
  if (::fstat(j->fd_, &st) != 0) return Errno("stat " + j->path_);
  j->size_ = static_cast<uint64_t>(st.st_size);
  return j;
}

Journal::~Journal() {
  if (fd_ >= 0) {
    ::fsync(fd_);
    ::close(fd_);
  }
}

Status Journal::Replay(const std::function<Status(const JournalRecord&)>& apply, bool recover,
                       std::string* warning) {
  std::lock_guard lock(mu_);
  std::string data(size_, '\0');
  size_t got = 0;
  while (got < size_) {
    ssize_t r = ::pread(fd_, data.data() + got, size_ - got, static_cast<off_t>(got));
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) return Errno("read " + path_);
    got += static_cast<size_t>(r);
  }
  auto truncate_tail = [&](uint64_t keep) -> Status {
    if (::ftruncate(fd_, static_cast<off_t>(keep)) != 0) return Errno("truncate " + path_);
    size_ = keep;
    return Status::Ok();
  };
  if (data.size() < kHeaderSize) {
    // Empty, or the header itself was cut short: start afresh.
    if (!data.empty() && std::memcmp(data.data(), kHeader, data.size()) != 0) {
      return Status::Corrupt(path_ + ": not a scenekb journal (bad header)");
    }
    if (Status st = truncate_tail(0); !st.ok()) return st;
    if (!WriteAll(fd_, kHeader, kHeaderSize)) return Errno("write " + path_);
    ::lseek(fd_, 0, SEEK_END);
    size_ = kHeaderSize;
    return Status::Ok();
  }
  if (std::memcmp(data.data(), kHeader, kHeaderSize) != 0) {
    return Status::Corrupt(path_ + ": not a scenekb journal (bad header)");
  }
  size_t pos = kHeaderSize;
  int64_t last_step = -1;
  // Corruption at `pos`: report, or set the rest aside and keep the prefix.
  auto corrupt = [&](const std::string& msg) -> Status {
    if (!recover) return Status::Corrupt(msg);
    std::string aside = fmt::format("{}.corrupt-{}", path_, pos);
    int afd = ::open(aside.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (afd < 0) return Errno("open " + aside);
    bool ok = WriteAll(afd, data.data() + pos, data.size() - pos) && ::fsync(afd) == 0;
    ::close(afd);
    if (!ok) return Errno("write " + aside);
    if (Status st = truncate_tail(pos); !st.ok()) return st;
    if (warning) *warning = msg + "; the rest was moved to " + aside;
    return Status::Ok();
  };
  while (pos < data.size()) {
    if (data.size() - pos < 8) break;  // partial record header: crash tail
    uint32_t len, crc;
    std::memcpy(&len, data.data() + pos, 4);
    std::memcpy(&crc, data.data() + pos + 4, 4);
    if (len == 0 || len > kMaxPayload) {
      return corrupt(fmt::format(
          "{}: bad record length {} at byte {} (after step {}); the {} bytes before it are "
          "valid and were loaded",
          path_, len, pos, last_step, pos));
    }
    if (data.size() - pos - 8 < len) break;  // partial payload: crash tail
    const char* payload = data.data() + pos + 8;
    if (Crc32(payload, len) != crc) {
      return corrupt(fmt::format(
          "{}: checksum mismatch in the record at byte {} (after step {}); the {} bytes "
          "before it are valid and were loaded",
          path_, pos, last_step, pos));
    }
    Reader rd(payload + 1, len - 1);
    JournalRecord rec;
    bool ok = true;
    if (payload[0] == 'S') {
      rec.kind = JournalRecord::Kind::kStep;
      ok = rd.Get(&rec.step) && rd.Get(&rec.stamp_s) && rd.GetFacts(&rec.added) &&
           rd.GetFacts(&rec.removed) && rd.done();
    } else if (payload[0] == 'E') {
      rec.kind = JournalRecord::Kind::kExecuted;
      uint32_t n;
      ok = rd.Get(&n) && rd.GetBytes(n, &rec.executed_text) && rd.done();
    } else {
      ok = false;
    }
    if (!ok) {
      return corrupt(fmt::format(
          "{}: malformed record at byte {} (after step {}); the {} bytes before it are "
          "valid and were loaded",
          path_, pos, last_step, pos));
    }
    if (Status st = apply(rec); !st.ok()) {
      return corrupt(fmt::format("{}: record at byte {} (after step {}) cannot be applied: {}",
                                 path_, pos, last_step, st.ToString()));
    }
    if (rec.kind == JournalRecord::Kind::kStep) last_step = rec.step;
    pos += 8 + len;
  }
  if (pos < data.size()) {
    if (warning) {
      *warning = fmt::format(
          "{}: cut a partial last record of {} bytes at byte {} (after step {}; a crash while "
          "writing it)",
          path_, data.size() - pos, pos, last_step);
    }
    if (Status st = truncate_tail(pos); !st.ok()) return st;
  }
  return Status::Ok();
}

std::string Journal::EncodeStep(int64_t step, double stamp_s, const std::vector<Fact>& added,
                                const std::vector<Fact>& removed) {
  std::string p;
  p.push_back('S');
  Put<int64_t>(&p, step);
  Put<double>(&p, stamp_s);
  Put<uint32_t>(&p, static_cast<uint32_t>(added.size()));
  for (const auto& f : added) PutFact(&p, f);
  Put<uint32_t>(&p, static_cast<uint32_t>(removed.size()));
  for (const auto& f : removed) PutFact(&p, f);
  return p;
}

Status Journal::AppendRecord(const std::string& payload, bool counts_as_step) {
  std::string rec;
  rec.reserve(payload.size() + 8);
  Put<uint32_t>(&rec, static_cast<uint32_t>(payload.size()));
  Put<uint32_t>(&rec, Crc32(payload.data(), payload.size()));
  rec += payload;
  if (::pwrite(fd_, rec.data(), rec.size(), static_cast<off_t>(size_)) !=
      static_cast<ssize_t>(rec.size())) {
    Status st = Errno("write " + path_);
    if (::ftruncate(fd_, static_cast<off_t>(size_)) != 0) {
      // Nothing more we can do; the next Replay drops the partial record.
    }
    return st;
  }
  size_ += rec.size();
  if (!counts_as_step || ++unsynced_ >= fsync_every_) {
    unsynced_ = 0;
    if (::fdatasync(fd_) != 0) return Errno("fsync " + path_);
  }
  return Status::Ok();
}

Result<uint64_t> Journal::AppendStep(int64_t step, double stamp_s,
                                     const std::vector<Fact>& added,
                                     const std::vector<Fact>& removed) {
  std::lock_guard lock(mu_);
  uint64_t mark = size_;
  if (Status st = AppendRecord(EncodeStep(step, stamp_s, added, removed), true); !st.ok()) {
    return st;
  }
  return mark;
}

Status Journal::AppendExecuted(const std::string& text) {
  std::lock_guard lock(mu_);
  std::string p;
  p.push_back('E');
  Put<uint32_t>(&p, static_cast<uint32_t>(text.size()));
  p += text;
  // Executions are rare and precious: always synced.
  return AppendRecord(p, /*counts_as_step=*/false);
}

void Journal::TruncateTo(uint64_t size) {
  std::lock_guard lock(mu_);
  if (::ftruncate(fd_, static_cast<off_t>(size)) == 0) size_ = size;
}

Status Journal::Sync() {
  std::lock_guard lock(mu_);
  unsynced_ = 0;
  if (::fdatasync(fd_) != 0) return Errno("fsync " + path_);
  return Status::Ok();
}

}  // namespace scenekb::prolog

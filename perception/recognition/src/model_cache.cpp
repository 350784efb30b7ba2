// The binary model cache (model_cache.h).
#include "model_cache.h"

#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <system_error>
#include <vector>

#include <fmt/format.h>
#include <opencv2/core.hpp>

#include "scenekb/bytes.h"

namespace fs = std::filesystem;

namespace scenekb::perception::model_cache {
namespace {

// Format 02: the payload checksum is the standard FNV-1a (01 used a mistyped
// offset basis).
constexpr char kMagic[8] = {'S', 'K', 'B', 'L', 'M', 'C', '0', '2'};

class Writer {
 public:
  template <typename T>
  void Put(T v) {
    static_assert(std::is_trivially_copyable_v<T>);
    out_.append(reinterpret_cast<const char*>(&v), sizeof(T));
  }
  void Bytes(const void* p, size_t n) { out_.append(static_cast<const char*>(p), n); }
  const std::string& bytes() const { return out_; }

 private:
  std::string out_;
};

// Mask encodings.
constexpr uint8_t kNoMask = 0, kRawMask = 1, kRunsMask = 2;

}  // namespace

std::string KeyOf(const std::string& templates, const std::string& views, int pyramid_levels) {
  std::error_code ec;
  std::string key = fmt::format("levels {}", pyramid_levels);
  for (const std::string& f : {templates, views}) {
    const auto size = fs::file_size(f, ec);
    if (ec) return "";
    const auto time = fs::last_write_time(f, ec);
    if (ec) return "";
    key += fmt::format(" {} {}", size, static_cast<long long>(time.time_since_epoch().count()));
  }
  return key;
}

Status Read(const std::string& file, const std::string& key, ObjectModel* m) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return Status::NotFound(fmt::format("{}: no cache", file));
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto corrupt = [&](const char* what) { return Status::Corrupt(fmt::format("{}: {}", file, what)); };
  ByteReader head(text.data(), text.size());
  char magic[sizeof(kMagic)];
  uint32_t key_size = 0;
  uint64_t payload_size = 0, checksum = 0;
  if (!head.Bytes(magic, sizeof(magic)) || std::memcmp(magic, kMagic, sizeof(kMagic)) != 0 ||
      !head.Get(&key_size) || key_size > 4096)
    return corrupt("not a model cache of this format");
  std::string stored(key_size, '\0');
  if (!head.Bytes(stored.data(), key_size)) return corrupt("truncated");
  if (stored != key) return Status::NotFound(fmt::format("{}: stale", file));
  if (!head.Get(&payload_size) || !head.Get(&checksum)) return corrupt("truncated");
  const size_t offset = sizeof(kMagic) + sizeof(uint32_t) + key_size + 2 * sizeof(uint64_t);
  if (text.size() != offset + payload_size) return corrupt("truncated");
  // FNV-1a over the payload: a cache damaged on disk is read as corrupt.
  if (Fnv1a64({text.data() + offset, payload_size}) != checksum) return corrupt("checksum differs");

  ByteReader r(text.data() + offset, payload_size);
  int32_t rows = 0, cols = 0;
  if (!r.Get(&rows) || !r.Get(&cols) || rows < 0 || cols < 0 || rows > 4096 || cols > 4096)
    return corrupt("bad histogram");
  cv::Mat hist;
  if (rows > 0 && cols > 0) {
    hist.create(rows, cols, CV_32F);
    if (!r.Bytes(hist.data, hist.total() * sizeof(float))) return corrupt("truncated histogram");
  }
  uint32_t nviews = 0;
  if (!r.Get(&nviews) || nviews > 100000) return corrupt("bad view count");
  std::vector<ModelView> views(nviews);
  for (ModelView& v : views) {
    uint32_t ntemplates = 0;
    if (!r.Get(&v.depth_m) || !r.Get(&ntemplates) || ntemplates > 64) return corrupt("bad view");
    v.templates.resize(ntemplates);
    for (cv::linemod::Template& t : v.templates) {
      int32_t w = 0, h = 0, level = 0;
      uint32_t nf = 0;
      if (!r.Get(&w) || !r.Get(&h) || !r.Get(&level) || !r.Get(&nf) || nf > 4096)
        return corrupt("bad template");
      t.width = w;
      t.height = h;
      t.pyramid_level = level;
      t.features.resize(nf);
      for (cv::linemod::Feature& f : t.features) {
        int16_t x = 0, y = 0;
        uint8_t label = 0;
        if (!r.Get(&x) || !r.Get(&y) || !r.Get(&label)) return corrupt("truncated features");
        f = cv::linemod::Feature(x, y, label);
      }
    }
    uint8_t encoding = 0;
    int32_t mr = 0, mc = 0;
    if (!r.Get(&encoding) || !r.Get(&mr) || !r.Get(&mc) || mr < 0 || mc < 0 || mr > 8192 || mc > 8192)
      return corrupt("bad mask");
    if (encoding == kNoMask) continue;
    if (encoding == kRawMask) {
      cv::Mat image(mr, mc, CV_8UC1);
      if (!r.Bytes(image.data, image.total())) return corrupt("truncated mask");
      v.mask = ViewMask(image);
    } else if (encoding == kRunsMask) {
      uint32_t nruns = 0;
      if (!r.Get(&nruns) || nruns > r.remaining() / sizeof(uint32_t)) return corrupt("truncated mask");
      std::vector<uint32_t> runs(nruns);
      if (!r.Bytes(runs.data(), runs.size() * sizeof(uint32_t))) return corrupt("truncated mask");
      if (!v.mask.AssignRuns(mr, mc, std::move(runs))) return corrupt("bad mask runs");
    } else {
      return corrupt("unknown mask encoding");
    }
  }
  if (!r.done()) return corrupt("trailing bytes");
  m->hs_hist = hist;
  m->views = std::move(views);
  return Status::Ok();
}

Status Write(const std::string& file, const std::string& key, const ObjectModel& m) {
  if (key.empty()) return Status::InvalidArgument("model cache: no key");
  Writer w;
  const cv::Mat& hist = m.hs_hist;
  if (!hist.empty() && (hist.type() != CV_32F || hist.dims != 2 || !hist.isContinuous()))
    return Status::InvalidArgument("model cache: histogram is not a continuous 2-D CV_32F");
  w.Put<int32_t>(hist.empty() ? 0 : hist.rows);
  w.Put<int32_t>(hist.empty() ? 0 : hist.cols);
  if (!hist.empty()) w.Bytes(hist.data, hist.total() * sizeof(float));
  w.Put<uint32_t>(static_cast<uint32_t>(m.views.size()));
  for (const ModelView& v : m.views) {
    w.Put<double>(v.depth_m);
    w.Put<uint32_t>(static_cast<uint32_t>(v.templates.size()));
    for (const cv::linemod::Template& t : v.templates) {
      w.Put<int32_t>(t.width);
      w.Put<int32_t>(t.height);
      w.Put<int32_t>(t.pyramid_level);
      w.Put<uint32_t>(static_cast<uint32_t>(t.features.size()));
      for (const cv::linemod::Feature& f : t.features) {
        constexpr int lo = std::numeric_limits<int16_t>::min(), hi = std::numeric_limits<int16_t>::max();
        if (f.x < lo || f.x > hi || f.y < lo || f.y > hi || f.label < 0 || f.label > 255)
          return Status::InvalidArgument("model cache: feature out of range");
        w.Put<int16_t>(static_cast<int16_t>(f.x));
        w.Put<int16_t>(static_cast<int16_t>(f.y));
        w.Put<uint8_t>(static_cast<uint8_t>(f.label));
      }
    }
    if (v.mask.empty()) {
      w.Put<uint8_t>(kNoMask);
      w.Put<int32_t>(0);
      w.Put<int32_t>(0);
      continue;
    }
    // The mask's own runs (ViewMask): the cache holds what the model holds.
    const std::vector<uint32_t>& runs = v.mask.runs();
    w.Put<uint8_t>(kRunsMask);
    w.Put<int32_t>(v.mask.rows());
    w.Put<int32_t>(v.mask.cols());
    w.Put<uint32_t>(static_cast<uint32_t>(runs.size()));
    w.Bytes(runs.data(), runs.size() * sizeof(uint32_t));
  }
  Writer head;
  head.Bytes(kMagic, sizeof(kMagic));
  head.Put<uint32_t>(static_cast<uint32_t>(key.size()));
  head.Bytes(key.data(), key.size());
  head.Put<uint64_t>(w.bytes().size());
  head.Put<uint64_t>(Fnv1a64(w.bytes()));

  // A temporary per process and call: two loaders of one library (other
  // processes, other threads) never share one.
  static std::atomic<unsigned> calls{0};
  const std::string tmp = fmt::format("{}.tmp{}-{}", file, static_cast<long>(::getpid()), calls++);
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return Status::IoError(fmt::format("{}: cannot write: {}", tmp, std::strerror(errno)));
    out << head.bytes() << w.bytes();
    out.flush();
    if (!out) {
      out.close();
      std::error_code ec;
      fs::remove(tmp, ec);
      return Status::IoError(fmt::format("{}: write failed", tmp));
    }
  }
  std::error_code ec;
  fs::rename(tmp, file, ec);
  if (ec) {
    fs::remove(tmp, ec);
    return Status::IoError(fmt::format("{}: cannot rename into place", file));
  }
  return Status::Ok();
}

}  // namespace scenekb::perception::model_cache

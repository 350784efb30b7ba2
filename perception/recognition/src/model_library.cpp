// Object models on disk (model.h) and the model library (model_library.h).
#include "scenekb/perception/recognition/model_library.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <system_error>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "linemod_internal.h"
#include "model_cache.h"
#include "scenekb/perception/segmentation/hs_histogram.h"

namespace fs = std::filesystem;

namespace scenekb::perception {
namespace {

constexpr int kFormat = 1;
constexpr char kModelJson[] = "model.json";
constexpr char kTemplates[] = "templates.yml.gz";
constexpr char kViews[] = "views.yml.gz";

std::string Join(const std::string& dir, const char* file) { return (fs::path(dir) / file).string(); }

// Writes through a temporary next to `path` and renames it into place.
Status WriteTextFile(const std::string& path, const std::string& text) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return Status::IoError(fmt::format("{}: cannot write: {}", tmp, std::strerror(errno)));
    out << text;
    out.flush();
    if (!out) return Status::IoError(fmt::format("{}: write failed", tmp));
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return Status::IoError(fmt::format("{}: cannot rename into place: {}", path, ec.message()));
  return Status::Ok();
}

// FileStorage picks its format from the name, so temporaries keep the suffix.
std::string TempFor(const std::string& path) {
  fs::path p(path);
  return (p.parent_path() / ("tmp-" + p.filename().string())).string();
}

Status Commit(const std::string& tmp, const std::string& path) {
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return Status::IoError(fmt::format("{}: cannot rename into place: {}", path, ec.message()));
  return Status::Ok();
}

// SCENEKB_MODEL_CACHE=0 reads every model from its YAML (and writes no
// cache): for measuring what the cache saves.
bool ModelCacheEnabled() {
  static const bool on = [] {
    const char* e = std::getenv("SCENEKB_MODEL_CACHE");
    return !(e && std::string(e) == "0");
  }();
  return on;
}

bool KnownAtom(const std::string& s) { return IsValidModelName(s) || s == "none"; }

nlohmann::json ToJson(const ObjectModel& m) {
  nlohmann::json j;
  j["format"] = kFormat;
  j["name"] = m.name;
  j["type"] = m.type.empty() ? m.name : m.type;
  j["shape"] = m.shape;
  j["color"] = m.color;
  j["material"] = m.material;
  j["size"] = {m.size.x(), m.size.y(), m.size.z()};
  j["learned"] = m.learned;
  j["origin"] = m.origin;
  j["linemod"] = {{"modalities", {"ColorGradient", "DepthNormal"}},
                  {"pyramid_levels", m.pyramid_levels},
                  {"views", m.views.size()}};
  return j;
}

Status FromJson(const nlohmann::json& j, const std::string& file, ObjectModel* m) {
  auto bad = [&](const std::string& what) { return Status::Corrupt(fmt::format("{}: {}", file, what)); };
  if (!j.is_object()) return bad("not a JSON object");
  if (!j.contains("format") || !j["format"].is_number_integer() || j["format"].get<int>() != kFormat)
    return bad(fmt::format("missing or unsupported \"format\" (expected {})", kFormat));
  auto str = [&](const char* key, std::string* out, bool required) -> Status {
    if (!j.contains(key)) return required ? bad(fmt::format("missing \"{}\"", key)) : Status::Ok();
    if (!j[key].is_string()) return bad(fmt::format("\"{}\" is not a string", key));
    *out = j[key].get<std::string>();
    return Status::Ok();
  };
  for (auto [key, out, req] : {std::tuple{"name", &m->name, true}, {"type", &m->type, false},
                               {"shape", &m->shape, false}, {"color", &m->color, false},
                               {"material", &m->material, false}, {"origin", &m->origin, false}}) {
    if (Status s = str(key, out, req); !s.ok()) return s;
  }
  if (m->type.empty()) m->type = m->name;
  if (j.contains("size")) {
    const auto& s = j["size"];
    if (!s.is_array() || s.size() != 3 || !s[0].is_number() || !s[1].is_number() || !s[2].is_number())
      return bad("\"size\" must be [x, y, z] in metres");
    m->size = {s[0].get<double>(), s[1].get<double>(), s[2].get<double>()};
  }
  if (j.contains("learned")) {
    if (!j["learned"].is_boolean()) return bad("\"learned\" is not a boolean");
    m->learned = j["learned"].get<bool>();
  }
  if (!j.contains("linemod") || !j["linemod"].is_object()) return bad("missing \"linemod\"");
  const auto& lm = j["linemod"];
  if (!lm.contains("pyramid_levels") || !lm["pyramid_levels"].is_number_integer())
    return bad("missing \"linemod.pyramid_levels\"");
  m->pyramid_levels = lm["pyramid_levels"].get<int>();
  if (lm.contains("modalities") &&
      lm["modalities"] != nlohmann::json({"ColorGradient", "DepthNormal"}))
    return bad("\"linemod.modalities\" must be [\"ColorGradient\", \"DepthNormal\"]");
  return Status::Ok();
}

Status ReadTemplates(const std::string& file, ObjectModel* m) {
  if (!fs::exists(file)) return Status::NotFound(fmt::format("{}: missing", file));
  try {
    cv::FileStorage in(file, cv::FileStorage::READ);
    if (!in.isOpened()) return Status::Corrupt(fmt::format("{}: cannot be opened or parsed", file));
    cv::Ptr<cv::linemod::Detector> det = linemod_internal::MakeIoDetector(m->pyramid_levels);
    cv::FileNode root = in.root();
    if (root["template_pyramids"].empty() || !root["template_pyramids"].isSeq())
      return Status::Corrupt(fmt::format("{}: no template_pyramids", file));
    if (root["modalities"].size() != 2 || (int)root["pyramid_levels"] != m->pyramid_levels)
      return Status::Corrupt(fmt::format("{}: modalities or pyramid_levels disagree with {}", file,
                                         kModelJson));
    const std::string id = det->readClass(root, m->name);
    const int n = det->numTemplates(id);
    m->views.assign(static_cast<size_t>(n), ModelView{});
    for (int i = 0; i < n; ++i) {
      m->views[static_cast<size_t>(i)].templates = det->getTemplates(id, i);
      if (std::string err = linemod_internal::CheckTemplates(m->views[static_cast<size_t>(i)].templates,
                                                             m->pyramid_levels);
          !err.empty())
        return Status::Corrupt(fmt::format("{}: template pyramid {}: {}", file, i, err));
    }
  } catch (const cv::Exception& e) {
    return Status::Corrupt(fmt::format("{}: cannot be parsed: {}", file, e.what()));
  }
  return Status::Ok();
}

Status ReadViews(const std::string& file, ObjectModel* m) {
  if (!fs::exists(file)) return Status::NotFound(fmt::format("{}: missing", file));
  try {
    cv::FileStorage in(file, cv::FileStorage::READ);
    if (!in.isOpened()) return Status::Corrupt(fmt::format("{}: cannot be opened or parsed", file));
    in["hs_hist"] >> m->hs_hist;
    cv::FileNode views = in["views"];
    if (!views.isSeq() && !(views.empty() && m->views.empty()))
      return Status::Corrupt(fmt::format("{}: no views list", file));
    if (views.size() != m->views.size())
      return Status::Corrupt(fmt::format("{}: {} views but {} template pyramids in {}", file,
                                         views.size(), m->views.size(), kTemplates));
    size_t i = 0;
    for (cv::FileNodeIterator it = views.begin(); it != views.end(); ++it, ++i) {
      ModelView& v = m->views[i];
      v.depth_m = (double)(*it)["depth_m"];
      cv::Mat png;
      (*it)["mask_png"] >> png;
      if (!png.empty()) {
        const cv::Mat image = cv::imdecode(png, cv::IMREAD_GRAYSCALE);
        if (image.empty()) return Status::Corrupt(fmt::format("{}: view {}: mask does not decode", file, i));
        v.mask = ViewMask(image);
      }
    }
  } catch (const cv::Exception& e) {
    return Status::Corrupt(fmt::format("{}: cannot be parsed: {}", file, e.what()));
  }
  return Status::Ok();
}

}  // namespace

ViewMask::ViewMask(const cv::Mat& image) {
  if (image.empty() || image.type() != CV_8UC1) return;
  rows_ = image.rows;
  cols_ = image.cols;
  bool inside = false;
  uint32_t run = 0;
  for (int y = 0; y < image.rows; ++y) {
    const uint8_t* row = image.ptr<uint8_t>(y);
    for (int x = 0; x < image.cols; ++x) {
      if ((row[x] != 0) != inside) {
        runs_.push_back(run);
        run = 0;
        inside = !inside;
      }
      ++run;
    }
  }
  runs_.push_back(run);
}

bool ViewMask::AssignRuns(int rows, int cols, std::vector<uint32_t> runs) {
  if (rows < 0 || cols < 0) return false;
  const uint64_t total = static_cast<uint64_t>(rows) * static_cast<uint64_t>(cols);
  uint64_t sum = 0;
  for (uint32_t r : runs) sum += r;
  if (sum != total) return false;
  // Canonical (ViewMask() would give the same runs): an empty run past the
  // first joins its neighbours.
  std::vector<uint32_t> canonical;
  canonical.reserve(runs.size());
  for (size_t i = 0; i < runs.size(); ++i) {
    if (runs[i] == 0 && i > 0 && i + 1 < runs.size()) {
      canonical.back() += runs[++i];
      continue;
    }
    if (runs[i] == 0 && i > 0) continue;  // a last empty run
    canonical.push_back(runs[i]);
  }
  if (total == 0) canonical.clear();
  rows_ = rows;
  cols_ = cols;
  runs_ = std::move(canonical);
  return true;
}

cv::Mat ViewMask::Image() const {
  if (empty()) return {};
  cv::Mat out(rows_, cols_, CV_8UC1);
  CopyTo(cv::Rect(0, 0, cols_, rows_), out);
  return out;
}

void ViewMask::CopyTo(const cv::Rect& roi, cv::Mat dst) const {
  const cv::Rect r = roi & cv::Rect(0, 0, cols_, rows_);
  if (dst.empty() || dst.type() != CV_8UC1) return;
  dst.setTo(0);
  if (r.area() <= 0) return;
  // Inside runs, cut at the rows they span, clipped to the roi's columns.
  uint64_t at = 0;
  const uint64_t w = static_cast<uint64_t>(cols_);
  for (size_t i = 0; i < runs_.size(); ++i) {
    const uint64_t begin = at, end = at + runs_[i];
    at = end;
    if (i % 2 == 0 || begin == end) continue;  // outside
    for (uint64_t p = begin; p < end;) {
      const int y = static_cast<int>(p / w);
      const uint64_t row_end = std::min(end, (p / w + 1) * w);
      if (y >= r.y + r.height) return;
      if (y >= r.y) {
        const int x0 = std::max(static_cast<int>(p % w), r.x);
        const int x1 = std::min(static_cast<int>(row_end - static_cast<uint64_t>(y) * w), r.x + r.width);
        if (x1 > x0 && y - roi.y < dst.rows && x0 - roi.x + (x1 - x0) <= dst.cols)
          std::memset(dst.ptr<uint8_t>(y - roi.y) + (x0 - roi.x), 255, static_cast<size_t>(x1 - x0));
      }
      p = row_end;
    }
  }
}

bool IsValidModelName(std::string_view name) {
  if (name.empty() || name.size() > 64 || name[0] == '-') return false;
  return std::all_of(name.begin(), name.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
           c == '-';
  });
}

Status ValidateModel(const ObjectModel& m) {
  auto bad = [&](const std::string& what) {
    return Status::InvalidArgument(fmt::format("model '{}': {}", m.name, what));
  };
  if (!IsValidModelName(m.name)) return bad("name must be 1-64 of [A-Za-z0-9_-]");
  for (const std::string* a : {&m.shape, &m.color, &m.material}) {
    if (!KnownAtom(*a)) return bad(fmt::format("attribute '{}' is not a plain atom", *a));
  }
  if (!m.size.allFinite() || (m.size.array() < 0).any() || (m.size.array() > 20).any())
    return bad("size must be three finite extents in [0, 20] m");
  if (m.pyramid_levels < 1 || m.pyramid_levels > 4) return bad("pyramid_levels must be in [1, 4]");
  if (!m.hs_hist.empty()) {
    const HsHistogramParams hp;
    if (m.hs_hist.type() != CV_32F || m.hs_hist.dims != 2 || m.hs_hist.rows != hp.h_bins ||
        m.hs_hist.cols != hp.s_bins || !cv::checkRange(m.hs_hist))
      return bad(fmt::format("hs_hist must be a finite {}x{} CV_32F histogram", hp.h_bins, hp.s_bins));
  }
  for (size_t i = 0; i < m.views.size(); ++i) {
    const ModelView& v = m.views[i];
    if (std::string err = linemod_internal::CheckTemplates(v.templates, m.pyramid_levels); !err.empty())
      return bad(fmt::format("view {}: {}", i, err));
    if (!v.mask.empty() && (v.mask.cols() != v.width() || v.mask.rows() != v.height()))
      return bad(fmt::format("view {}: mask is not {}x{}", i, v.width(), v.height()));
    if (!std::isfinite(v.depth_m) || v.depth_m < 0 || v.depth_m > 100)
      return bad(fmt::format("view {}: depth_m {} out of range", i, v.depth_m));
  }
  return Status::Ok();
}

Status SaveModel(const ObjectModel& m, const std::string& dir) {
  if (Status s = ValidateModel(m); !s.ok()) return s;
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return Status::IoError(fmt::format("{}: cannot create directory: {}", dir, ec.message()));

  const std::string templates = Join(dir, kTemplates);
  const std::string views = Join(dir, kViews);
  // The old cache is of the files replaced now (its key would differ anyway).
  fs::remove(Join(dir, model_cache::kFile), ec);
  try {
    cv::Ptr<cv::linemod::Detector> det = linemod_internal::MakeIoDetector(m.pyramid_levels);
    for (const ModelView& v : m.views) det->addSyntheticTemplate(v.templates, m.name);
    {
      cv::FileStorage out(TempFor(templates), cv::FileStorage::WRITE);
      if (!out.isOpened()) return Status::IoError(fmt::format("{}: cannot write", TempFor(templates)));
      if (m.views.empty()) {
        out << "class_id" << m.name << "modalities" << "[:" << "ColorGradient" << "DepthNormal" << "]"
            << "pyramid_levels" << m.pyramid_levels << "template_pyramids" << "[" << "]";
      } else {
        det->writeClass(m.name, out);
      }
    }
    {
      cv::FileStorage out(TempFor(views), cv::FileStorage::WRITE);
      if (!out.isOpened()) return Status::IoError(fmt::format("{}: cannot write", TempFor(views)));
      if (!m.hs_hist.empty()) out << "hs_hist" << m.hs_hist;
      out << "views" << "[";
      for (const ModelView& v : m.views) {
        out << "{" << "depth_m" << v.depth_m;
        if (!v.mask.empty()) {
          std::vector<uchar> png;
          cv::imencode(".png", v.mask.Image(), png);
          out << "mask_png" << cv::Mat(png, true);
        }
        out << "}";
      }
      out << "]";
    }
  } catch (const cv::Exception& e) {
    return Status::IoError(fmt::format("{}: writing templates failed: {}", dir, e.what()));
  }
  if (Status s = Commit(TempFor(templates), templates); !s.ok()) return s;
  if (Status s = Commit(TempFor(views), views); !s.ok()) return s;
  // The cache of the files just written, from the model itself (what parsing
  // them gives back), so even the first load of a trained or learned model
  // skips the YAML; failing to write it only costs that first load.
  if (ModelCacheEnabled()) {
    if (const std::string key = model_cache::KeyOf(templates, views, m.pyramid_levels);
        !key.empty()) {
      (void)model_cache::Write(Join(dir, model_cache::kFile), key, m);
    }
  }
  // model.json last: a directory with a model.json has its other files.
  return WriteTextFile(Join(dir, kModelJson), ToJson(m).dump(2) + "\n");
}

Result<ObjectModel> LoadModel(const std::string& dir) {
  const std::string json_file = Join(dir, kModelJson);
  std::ifstream in(json_file, std::ios::binary);
  if (!in) {
    if (!fs::exists(json_file)) return Status::NotFound(fmt::format("{}: missing", json_file));
    return Status::IoError(fmt::format("{}: cannot read: {}", json_file, std::strerror(errno)));
  }
  std::stringstream text;
  text << in.rdbuf();
  nlohmann::json j = nlohmann::json::parse(text.str(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return Status::Corrupt(fmt::format("{}: not valid JSON", json_file));
  ObjectModel m;
  if (Status s = FromJson(j, json_file, &m); !s.ok()) return s;
  const std::string dir_name = fs::path(dir).lexically_normal().filename().string().empty()
                                   ? fs::path(dir).lexically_normal().parent_path().filename().string()
                                   : fs::path(dir).lexically_normal().filename().string();
  if (m.name != dir_name)
    return Status::Corrupt(fmt::format("{}: name '{}' does not match its directory '{}'", json_file,
                                       m.name, dir_name));
  // Templates, masks and histogram from the binary cache when it is of
  // these YAML files, else parsed from them (and the cache rewritten).
  const std::string templates = Join(dir, kTemplates), views = Join(dir, kViews);
  const std::string cache = Join(dir, model_cache::kFile);
  const std::string key =
      ModelCacheEnabled() ? model_cache::KeyOf(templates, views, m.pyramid_levels) : std::string();
  const bool cached = !key.empty() && model_cache::Read(cache, key, &m).ok();
  if (!cached) {
    if (Status s = ReadTemplates(templates, &m); !s.ok()) return s;
    if (Status s = ReadViews(views, &m); !s.ok()) return s;
  }
  if (Status s = ValidateModel(m); !s.ok())
    return Status::Corrupt(fmt::format("{}: {}", dir, s.message()));
  // A read-only library just stays uncached.
  if (!cached && !key.empty()) (void)model_cache::Write(cache, key, m);
  return m;
}

// ---------------------------------------------------------------- library

Status ModelLibrary::Load(const std::string& dir, bool create) {
  std::error_code ec;
  if (!fs::exists(dir, ec)) {
    if (!create) return Status::NotFound(fmt::format("{}: model library directory missing", dir));
    fs::create_directories(dir, ec);
    if (ec) return Status::IoError(fmt::format("{}: cannot create: {}", dir, ec.message()));
  }
  if (!fs::is_directory(dir, ec)) return Status::InvalidArgument(fmt::format("{}: not a directory", dir));
  std::vector<fs::path> subdirs;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.empty() || name[0] == '.' || name.rfind("tmp-", 0) == 0) continue;
    if (it->is_directory(ec)) subdirs.push_back(it->path());
  }
  if (ec) return Status::IoError(fmt::format("{}: cannot list: {}", dir, ec.message()));
  std::sort(subdirs.begin(), subdirs.end());

  std::vector<std::shared_ptr<const ObjectModel>> models;
  std::vector<Status> errors;
  for (const fs::path& p : subdirs) {
    Result<ObjectModel> m = LoadModel(p.string());
    if (!m.ok()) {
      errors.push_back(m.status());
      continue;
    }
    models.push_back(std::make_shared<const ObjectModel>(std::move(m).value()));
  }
  directory_ = dir;
  models_ = std::move(models);
  load_errors_ = std::move(errors);
  ++generation_;
  return Status::Ok();
}

Status ModelLibrary::Add(ObjectModel model, bool replace) {
  if (model.type.empty()) model.type = model.name;
  if (Status s = ValidateModel(model); !s.ok()) return s;
  auto it = std::lower_bound(models_.begin(), models_.end(), model.name,
                             [](const auto& m, const std::string& n) { return m->name < n; });
  const bool exists = it != models_.end() && (*it)->name == model.name;
  if (exists && !replace)
    return Status::InvalidArgument(fmt::format("model '{}' already in the library", model.name));
  if (!directory_.empty()) {
    if (Status s = SaveModel(model, (fs::path(directory_) / model.name).string()); !s.ok()) return s;
  }
  auto ptr = std::make_shared<const ObjectModel>(std::move(model));
  if (exists) {
    *it = std::move(ptr);
  } else {
    models_.insert(it, std::move(ptr));
  }
  ++generation_;
  return Status::Ok();
}

std::shared_ptr<const ObjectModel> ModelLibrary::Find(std::string_view name) const {
  auto it = std::lower_bound(models_.begin(), models_.end(), name,
                             [](const auto& m, std::string_view n) { return m->name < n; });
  if (it != models_.end() && (*it)->name == name) return *it;
  return nullptr;
}

std::vector<std::string> ModelLibrary::Names() const {
  std::vector<std::string> names;
  for (const auto& m : models_) names.push_back(m->name);
  return names;
}

std::string ModelLibrary::NextName(std::string_view prefix) const {
  long best = 0;
  // Names on disk count too: a model that failed to load keeps its name.
  std::vector<std::string> names = Names();
  std::error_code ec;
  if (!directory_.empty()) {
    for (fs::directory_iterator it(directory_, ec), end; !ec && it != end; it.increment(ec))
      names.push_back(it->path().filename().string());
  }
  for (const std::string& name : names) {
    std::string_view n = name;
    if (n.substr(0, prefix.size()) != prefix) continue;
    std::string_view rest = n.substr(prefix.size());
    if (rest.empty() || rest.size() > 9 ||
        !std::all_of(rest.begin(), rest.end(), [](char c) { return c >= '0' && c <= '9'; }))
      continue;
    best = std::max(best, std::stol(std::string(rest)));
  }
  return fmt::format("{}{}", prefix, best + 1);
}

}  // namespace scenekb::perception

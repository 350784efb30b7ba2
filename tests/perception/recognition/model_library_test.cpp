// Object models on disk and the model library: round trips, corrupt files
// (clear error naming the file, the rest still loads), names.
#include "scenekb/perception/recognition/model_library.h"

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "scenekb/perception/recognition/training.h"
#include "scenekb/perception/segmentation/hs_histogram.h"
#include "support/temp_dir.h"

#include "../../../perception/recognition/src/model_cache.h"

namespace fs = std::filesystem;
namespace sp = scenekb::perception;
namespace smc = scenekb::perception::model_cache;

namespace {

// Temp directories named after this test.
struct TempDir : scenekb::testing::TempDir {
  TempDir() : scenekb::testing::TempDir("scenekb_model_test") {}
};

// An RGB-D image of a coloured rectangle at 0.9 m in front of a grey wall at
// 1.2 m, and its mask (a stand-in for a real masked crop).
struct Synthetic {
  cv::Mat color, depth, mask;
};
Synthetic MakeSynthetic(cv::Rect object, cv::Scalar bgr) {
  Synthetic s;
  s.color = cv::Mat(240, 320, CV_8UC3, cv::Scalar(128, 128, 128));
  s.depth = cv::Mat(240, 320, CV_16UC1, cv::Scalar(1200));
  s.mask = cv::Mat::zeros(240, 320, CV_8UC1);
  s.color(object).setTo(bgr);
  // A slanted front face gives the depth normals something to quantise.
  for (int v = object.y; v < object.y + object.height; ++v)
    for (int u = object.x; u < object.x + object.width; ++u)
      s.depth.at<uint16_t>(v, u) = static_cast<uint16_t>(880 + (u - object.x) / 2);
  s.mask(object).setTo(255);
  return s;
}

sp::ObjectModel MakeModel(const std::string& name, cv::Scalar bgr) {
  sp::ObjectModel m;
  m.name = name;
  m.type = "block";
  m.shape = "prism";
  m.color = "red";
  m.material = "wood";
  m.size = {0.1, 0.08, 0.06};
  m.origin = "test";
  for (cv::Rect r : {cv::Rect(100, 70, 90, 70), cv::Rect(110, 80, 70, 60)}) {
    Synthetic s = MakeSynthetic(r, bgr);
    auto view = sp::ExtractModelView(s.color, s.depth, s.mask, {});
    EXPECT_TRUE(view.ok()) << view.status().ToString();
    if (view.ok()) m.views.push_back(*view);
    m.hs_hist = sp::ComputeHsHistogram(s.color, s.mask);
  }
  return m;
}

// The views (templates, masks, depths) and histogram of `b` are those of `a`.
void ExpectSameViews(const sp::ObjectModel& a, const sp::ObjectModel& b) {
  ASSERT_EQ(b.views.size(), a.views.size());
  for (size_t i = 0; i < a.views.size(); ++i) {
    const auto& va = a.views[i];
    const auto& vb = b.views[i];
    ASSERT_EQ(va.templates.size(), vb.templates.size());
    for (size_t t = 0; t < va.templates.size(); ++t) {
      EXPECT_EQ(va.templates[t].width, vb.templates[t].width);
      EXPECT_EQ(va.templates[t].height, vb.templates[t].height);
      EXPECT_EQ(va.templates[t].pyramid_level, vb.templates[t].pyramid_level);
      ASSERT_EQ(va.templates[t].features.size(), vb.templates[t].features.size());
      for (size_t f = 0; f < va.templates[t].features.size(); ++f) {
        EXPECT_EQ(va.templates[t].features[f].x, vb.templates[t].features[f].x);
        EXPECT_EQ(va.templates[t].features[f].y, vb.templates[t].features[f].y);
        EXPECT_EQ(va.templates[t].features[f].label, vb.templates[t].features[f].label);
      }
    }
    ASSERT_EQ(va.mask.size(), vb.mask.size());
    EXPECT_TRUE(va.mask == vb.mask);
    if (!va.mask.empty()) {
      EXPECT_EQ(cv::norm(va.mask.Image(), vb.mask.Image(), cv::NORM_INF), 0);
    }
    EXPECT_NEAR(va.depth_m, vb.depth_m, 1e-9);
  }
  EXPECT_GT(sp::CompareHsHistograms(a.hs_hist, b.hs_hist), 0.999);
}

void WriteFile(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << text;
}


// A view's mask is held as runs (ViewMask): the image comes back (non-zero
// is inside), so does any part of it, runs with empty ones in between give
// the same mask, and runs that do not cover the mask are refused.
TEST(ViewMaskTest, RunsGiveTheImageAndItsPartsBack) {
  cv::Mat image = cv::Mat::zeros(37, 53, CV_8UC1);
  cv::circle(image, {20, 18}, 12, cv::Scalar(255), -1);
  cv::rectangle(image, cv::Rect(40, 0, 13, 5), cv::Scalar(7), -1);  // top right corner, not 255
  image.at<uint8_t>(0, 0) = 255;    // the first run (outside) is empty
  image.at<uint8_t>(36, 52) = 255;  // the last pixel
  const sp::ViewMask mask(image);
  ASSERT_EQ(mask.size(), image.size());
  const cv::Mat want = image > 0;
  EXPECT_EQ(cv::norm(mask.Image(), want, cv::NORM_INF), 0);
  EXPECT_EQ(mask.runs().front(), 0u);
  for (const cv::Rect roi : {cv::Rect(0, 0, 53, 37), cv::Rect(5, 3, 20, 30), cv::Rect(45, 0, 8, 10),
                             cv::Rect(50, 30, 10, 10), cv::Rect(0, 36, 53, 1)}) {
    cv::Mat got(roi.size(), CV_8UC1, cv::Scalar(99));
    mask.CopyTo(roi, got);
    cv::Mat expected = cv::Mat::zeros(roi.size(), CV_8UC1);
    const cv::Rect inside = roi & cv::Rect(0, 0, 53, 37);
    want(inside).copyTo(expected(inside - roi.tl()));
    EXPECT_EQ(cv::norm(got, expected, cv::NORM_INF), 0) << roi;
  }
  sp::ViewMask again;
  ASSERT_TRUE(again.AssignRuns(mask.rows(), mask.cols(), mask.runs()));
  EXPECT_TRUE(again == mask);
  // An inside run split by an empty outside one: the same mask.
  std::vector<uint32_t> split = mask.runs();
  size_t k = 1;
  while (k < split.size() && split[k] < 2) k += 2;
  ASSERT_LT(k, split.size());
  split[k] -= 1;
  split.insert(split.begin() + static_cast<long>(k) + 1, {0u, 1u});
  ASSERT_TRUE(again.AssignRuns(mask.rows(), mask.cols(), split));
  EXPECT_TRUE(again == mask);
  EXPECT_FALSE(again.AssignRuns(mask.rows(), mask.cols(), {1, 2, 3}));
  EXPECT_TRUE(again == mask);
  EXPECT_TRUE(sp::ViewMask(cv::Mat()).empty());
  EXPECT_TRUE(sp::ViewMask(cv::Mat::zeros(4, 4, CV_16UC1)).empty());
}

TEST(ModelTest, SaveLoadRoundTrip) {
  TempDir tmp;
  sp::ObjectModel m = MakeModel("red_block", cv::Scalar(30, 30, 200));
  ASSERT_EQ(m.views.size(), 2u);
  const std::string dir = (fs::path(tmp.path()) / "red_block").string();
  ASSERT_TRUE(sp::SaveModel(m, dir).ok());
  EXPECT_TRUE(fs::exists(fs::path(dir) / "model.json"));
  EXPECT_TRUE(fs::exists(fs::path(dir) / "templates.yml.gz"));
  auto back = sp::LoadModel(dir);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->name, "red_block");
  EXPECT_EQ(back->type, "block");
  EXPECT_EQ(back->shape, "prism");
  EXPECT_EQ(back->color, "red");
  EXPECT_EQ(back->material, "wood");
  EXPECT_NEAR(back->size.y(), 0.08, 1e-9);
  ExpectSameViews(m, *back);
}

// The binary cache beside the YAML (model_cache.h): written by SaveModel
// (or the first load), read by the next as long as the YAML files are unchanged, and
// ignored when stale, truncated or damaged (the YAML is read again).
TEST(ModelTest, BinaryCacheIsReadOnlyWhileTheYamlIsUnchanged) {
  TempDir tmp;
  const sp::ObjectModel m = MakeModel("red_block", cv::Scalar(30, 30, 200));
  const fs::path dir = fs::path(tmp.path()) / "red_block";
  const fs::path cache = dir / smc::kFile;
  ASSERT_TRUE(sp::SaveModel(m, dir.string()).ok());
  // SaveModel writes the cache of the files it wrote, from the model: it
  // must be what parsing the YAML gives (no cache: the YAML is read, and
  // the cache written again from that).
  ASSERT_TRUE(fs::exists(cache));
  auto saved = sp::LoadModel(dir.string());
  ASSERT_TRUE(saved.ok()) << saved.status().ToString();
  fs::remove(cache);
  auto first = sp::LoadModel(dir.string());
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  ExpectSameViews(m, *first);
  ExpectSameViews(*first, *saved);
  ASSERT_EQ(first->hs_hist.size(), saved->hs_hist.size());
  EXPECT_EQ(cv::norm(first->hs_hist, saved->hs_hist, cv::NORM_INF), 0.0);
  ASSERT_TRUE(fs::exists(cache));
  auto second = sp::LoadModel(dir.string());
  ASSERT_TRUE(second.ok()) << second.status().ToString();
  ExpectSameViews(m, *second);

  // A cache of the same key is what the next load returns: one whose first
  // view's depth differs from the YAML's shows it is read.
  auto current_key = [&] {
    return smc::KeyOf((dir / "templates.yml.gz").string(), (dir / "views.yml.gz").string(),
                      m.pyramid_levels);
  };
  const std::string key = current_key();
  ASSERT_FALSE(key.empty());
  sp::ObjectModel marked = m;
  marked.views[0].depth_m = 0.123;
  ASSERT_TRUE(smc::Write(cache.string(), key, marked).ok());
  auto from_cache = sp::LoadModel(dir.string());
  ASSERT_TRUE(from_cache.ok()) << from_cache.status().ToString();
  EXPECT_NEAR(from_cache->views[0].depth_m, 0.123, 1e-12);

  // The YAML touched: the cache is stale, the YAML's depth is back.
  const fs::path templates = dir / "templates.yml.gz";
  fs::last_write_time(templates, fs::last_write_time(templates) + std::chrono::seconds(2));
  auto stale = sp::LoadModel(dir.string());
  ASSERT_TRUE(stale.ok()) << stale.status().ToString();
  ExpectSameViews(m, *stale);

  // Damaged caches (a byte flipped, cut short) of the current key: the YAML.
  ASSERT_TRUE(smc::Write(cache.string(), current_key(), marked).ok());
  std::string bytes;
  {
    std::ifstream in(cache, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  ASSERT_GT(bytes.size(), 100u);
  std::string flipped = bytes;
  flipped[flipped.size() - 7] = static_cast<char>(flipped[flipped.size() - 7] ^ 0x5a);
  for (const std::string& damaged : {flipped, bytes.substr(0, bytes.size() / 2)}) {
    WriteFile(cache, damaged);
    auto back = sp::LoadModel(dir.string());
    ASSERT_TRUE(back.ok()) << back.status().ToString();
    ExpectSameViews(m, *back);
  }
  // Saving the model again replaces its cache (the marked one is gone).
  ASSERT_TRUE(smc::Write(cache.string(), current_key(), marked).ok());
  ASSERT_TRUE(sp::SaveModel(m, dir.string()).ok());
  sp::ObjectModel in_cache;
  in_cache.pyramid_levels = m.pyramid_levels;
  ASSERT_TRUE(smc::Read(cache.string(), current_key(), &in_cache).ok());
  ExpectSameViews(m, in_cache);
  auto resaved = sp::LoadModel(dir.string());
  ASSERT_TRUE(resaved.ok()) << resaved.status().ToString();
  ExpectSameViews(m, *resaved);
}

TEST(ModelTest, ValidateRejectsUnsafeTemplates) {
  sp::ObjectModel m = MakeModel("m", cv::Scalar(30, 30, 200));
  ASSERT_TRUE(sp::ValidateModel(m).ok());
  sp::ObjectModel bad = m;
  bad.views[0].templates[0].features.resize(64, bad.views[0].templates[0].features[0]);
  EXPECT_FALSE(sp::ValidateModel(bad).ok());  // > 63 features would break linemod
  bad = m;
  bad.views[0].templates[1].features[0].label = 9;
  EXPECT_FALSE(sp::ValidateModel(bad).ok());
  bad = m;
  bad.name = "../evil";
  EXPECT_FALSE(sp::ValidateModel(bad).ok());
}

TEST(ModelLibraryTest, AddSavesAndLoadFindsEveryModel) {
  TempDir tmp;
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(tmp.path()).ok());
  EXPECT_TRUE(lib.empty());
  ASSERT_TRUE(lib.Add(MakeModel("b_block", cv::Scalar(200, 60, 40))).ok());
  ASSERT_TRUE(lib.Add(MakeModel("a_block", cv::Scalar(30, 30, 200))).ok());
  EXPECT_FALSE(lib.Add(MakeModel("a_block", cv::Scalar(30, 30, 200))).ok());  // duplicate
  EXPECT_TRUE(lib.Add(MakeModel("a_block", cv::Scalar(30, 30, 200)), /*replace=*/true).ok());
  sp::ObjectModel bad = MakeModel("x", cv::Scalar(0, 0, 0));
  bad.name = "has space";
  EXPECT_EQ(lib.Add(bad).code(), scenekb::Status::Code::kInvalidArgument);

  sp::ModelLibrary again;
  ASSERT_TRUE(again.Load(tmp.path()).ok());
  EXPECT_TRUE(again.load_errors().empty());
  ASSERT_EQ(again.size(), 2u);
  EXPECT_EQ(again.Names(), (std::vector<std::string>{"a_block", "b_block"}));
  ASSERT_NE(again.Find("b_block"), nullptr);
  EXPECT_EQ(again.Find("b_block")->views.size(), 2u);
  EXPECT_EQ(again.Find("nope"), nullptr);
}

TEST(ModelLibraryTest, CorruptFilesNameTheFileAndTheRestLoads) {
  TempDir tmp;
  sp::ModelLibrary lib;
  ASSERT_TRUE(lib.Load(tmp.path()).ok());
  for (const char* n : {"good", "bad_json", "bad_templates", "bad_features", "missing_views"})
    ASSERT_TRUE(lib.Add(MakeModel(n, cv::Scalar(30, 30, 200))).ok());
  const fs::path root(tmp.path());
  WriteFile(root / "bad_json" / "model.json", "{\"format\": 1, \"name\": \"bad_json\", ");
  WriteFile(root / "bad_templates" / "templates.yml.gz", "this is not gzip, nor YAML");
  // Parses, but a template with a label linemod would index out of bounds.
  WriteFile(root / "bad_features" / "templates.yml.gz", "");
  fs::remove(root / "bad_features" / "templates.yml.gz");
  WriteFile(root / "bad_features" / "templates.yml",
            "%YAML:1.0\n---\nclass_id: bad_features\nmodalities: [ColorGradient, DepthNormal]\n"
            "pyramid_levels: 2\ntemplate_pyramids:\n  - template_id: 0\n    templates:\n"
            "      - {width: 10, height: 10, pyramid_level: 0, features: [[1, 1, 42]]}\n");
  // Gzip of it would be nicer; the loader reads templates.yml.gz only, so
  // rename the plain file: FileStorage sniffs the content, not the suffix.
  fs::rename(root / "bad_features" / "templates.yml", root / "bad_features" / "templates.yml.gz");
  fs::remove(root / "missing_views" / "views.yml.gz");
  fs::create_directories(root / "stray_dir");

  sp::ModelLibrary again;
  ASSERT_TRUE(again.Load(tmp.path()).ok());
  EXPECT_EQ(again.Names(), (std::vector<std::string>{"good"}));
  ASSERT_EQ(again.load_errors().size(), 5u);
  auto has_error = [&](const std::string& file) {
    for (const auto& e : again.load_errors())
      if (e.message().find(file) != std::string::npos) return true;
    return false;
  };
  EXPECT_TRUE(has_error((root / "bad_json" / "model.json").string()));
  EXPECT_TRUE(has_error((root / "bad_templates" / "templates.yml.gz").string()));
  EXPECT_TRUE(has_error((root / "bad_features" / "templates.yml.gz").string()));
  EXPECT_TRUE(has_error((root / "missing_views" / "views.yml.gz").string()));
  EXPECT_TRUE(has_error((root / "stray_dir" / "model.json").string()));
  for (const auto& e : again.load_errors()) EXPECT_FALSE(e.ok());
  // A new learned name does not reuse a name on disk.
  EXPECT_EQ(again.NextName("bad_json"), "bad_json1");
}

TEST(ModelLibraryTest, MissingDirectoryAndNextName) {
  TempDir tmp;
  sp::ModelLibrary lib;
  const std::string dir = (fs::path(tmp.path()) / "models").string();
  EXPECT_TRUE(lib.Load(dir).IsNotFound());
  ASSERT_TRUE(lib.Load(dir, /*create=*/true).ok());
  EXPECT_TRUE(fs::is_directory(dir));
  EXPECT_EQ(lib.NextName(), "unknown_1");
  ASSERT_TRUE(lib.Add(MakeModel("unknown_7", cv::Scalar(0, 200, 0))).ok());
  EXPECT_EQ(lib.NextName(), "unknown_8");
  EXPECT_EQ(lib.NextName("cube_"), "cube_1");
}

TEST(ModelLibraryTest, NameMustMatchDirectory) {
  TempDir tmp;
  sp::ObjectModel m = MakeModel("alpha", cv::Scalar(30, 30, 200));
  const fs::path dir = fs::path(tmp.path()) / "beta";
  ASSERT_TRUE(sp::SaveModel(m, dir.string()).ok());
  auto r = sp::LoadModel(dir.string());
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("model.json"), std::string::npos);
}

TEST(TrainingTest, TrainsFromMaskedCropFilesAndNamesMissingFiles) {
  TempDir tmp;
  const fs::path root(tmp.path());
  for (const char* d : {"color", "depth", "mask"}) fs::create_directories(root / d);
  int i = 0;
  for (cv::Rect r : {cv::Rect(100, 70, 90, 70), cv::Rect(120, 60, 80, 90)}) {
    Synthetic s = MakeSynthetic(r, cv::Scalar(40, 160, 40));
    const std::string n = "view" + std::to_string(i++) + ".png";
    ASSERT_TRUE(cv::imwrite((root / "color" / n).string(), s.color));
    ASSERT_TRUE(cv::imwrite((root / "depth" / n).string(), s.depth));
    ASSERT_TRUE(cv::imwrite((root / "mask" / n).string(), s.mask));
  }
  auto crops = sp::LoadCrops(tmp.path());
  ASSERT_TRUE(crops.ok()) << crops.status().ToString();
  ASSERT_EQ(crops->size(), 2u);
  EXPECT_EQ((*crops)[0].depth.at<uint16_t>(75, 105), 882);  // millimetres kept
  sp::ObjectModel attrs;
  attrs.name = "green_block";
  attrs.shape = "prism";
  attrs.color = "green";
  sp::TrainingStats st;
  auto m = sp::TrainFromCrops(attrs, *crops, {}, &st);
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_EQ(m->views.size(), 2u);
  EXPECT_EQ(st.views_ok, 2);
  EXPECT_EQ(m->origin, "crops");
  EXPECT_FALSE(m->hs_hist.empty());
  EXPECT_TRUE(sp::ValidateModel(*m).ok());

  fs::remove(root / "mask" / "view1.png");
  auto missing = sp::LoadCrops(tmp.path());
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.status().message().find((root / "mask" / "view1.png").string()), std::string::npos);
}

}  // namespace

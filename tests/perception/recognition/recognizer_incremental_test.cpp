// Recognizer::InsertModel / ExtendModel (a library that grows by learning)
// leave the recognizer as SetModels with the grown list does: the same
// detections, in the same order, on a rendered scene's frames.
#include <gtest/gtest.h>

#include <memory>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "scenekb/perception/pipeline.h"
#include "scenekb/perception/recognition/recognizer.h"
#include "scenekb/perception/sim/render_training.h"
#include "scenekb/perception/sim/renderer.h"
#include "scenekb/perception/sim/scene_description.h"
#include "support/data.h"
#include "support/trained_models.h"

namespace sp = scenekb::perception;

namespace {

using Models = std::vector<std::shared_ptr<const sp::ObjectModel>>;

std::vector<std::string> Keys(const sp::RecognitionResult& r) {
  std::vector<std::string> out;
  for (size_t i = 0; i < r.detections.size(); ++i) {
    const sp::Detection& d = r.detections[i];
    out.push_back(fmt::format("{} view {} seg {} box {},{},{}x{} {} {:.6f} {}", d.model, r.info[i].view,
                              d.segment_id, d.bbox.x, d.bbox.y, d.bbox.width, d.bbox.height, d.color,
                              d.similarity, static_cast<int>(d.source)));
  }
  return out;
}

class RecognizerIncremental : public ::testing::Test {
 protected:
  void SetUp() override {
    auto scene = sp::LoadScene(scenekb::testing::SourceDir() + "/examples/scenes/tabletop_ten.json");
    ASSERT_TRUE(scene.ok());
    sp::ModelLibrary lib;  // sorted by name, as the pipeline's
    const auto trained = scenekb::testing::TrainInto(lib, scene->objects);
    ASSERT_TRUE(trained.ok()) << trained.ToString();
    models_ = lib.models();
    auto renderer = sp::Renderer::Create(*scene);
    ASSERT_TRUE(renderer.ok());
    const auto config = sp::PipelineConfig::For(sp::Scenario::kTabletop);
    sp::Segmenter segmenter(config.segmentation);
    for (int i = 0; i < (*renderer)->frame_count(); i += 6) {
      frames_.push_back((*renderer)->Render(i).frame);
      auto seg = segmenter.Segment(frames_.back());
      ASSERT_TRUE(seg.ok());
      segs_.push_back(*seg);
    }
  }

  // Same detections as a recognizer made by SetModels(models_).
  void ExpectAsRebuilt(const sp::Recognizer& grown) {
    sp::Recognizer rebuilt(config_);
    ASSERT_TRUE(rebuilt.SetModels(models_).ok());
    ASSERT_EQ(grown.models().size(), rebuilt.models().size());
    for (size_t i = 0; i < models_.size(); ++i) EXPECT_EQ(grown.models()[i]->name, rebuilt.models()[i]->name);
    EXPECT_EQ(grown.template_count(), rebuilt.template_count());
    int detections = 0;
    for (size_t f = 0; f < frames_.size(); ++f) {
      auto a = rebuilt.Recognize(frames_[f], &segs_[f]);
      auto b = grown.Recognize(frames_[f], &segs_[f]);
      ASSERT_TRUE(a.ok() && b.ok());
      EXPECT_EQ(Keys(*a), Keys(*b)) << "frame " << f;
      detections += static_cast<int>(a->detections.size());
    }
    EXPECT_GT(detections, 20);
  }

  sp::RecognizerConfig config_ = sp::RecognizerConfig::Tabletop();
  Models models_;
  std::vector<sp::Frame> frames_;
  std::vector<sp::SegmentationResult> segs_;
};

TEST_F(RecognizerIncremental, InsertedModelsAsRebuilt) {
  // The first, a middle and the last model inserted one by one, the others there.
  sp::Recognizer grown(config_);
  const std::vector<size_t> later = {0, models_.size() / 2, models_.size() - 1};
  Models start;
  for (size_t i = 0; i < models_.size(); ++i)
    if (std::find(later.begin(), later.end(), i) == later.end()) start.push_back(models_[i]);
  ASSERT_TRUE(grown.SetModels(start).ok());
  for (size_t i : {models_.size() / 2, size_t{0}, models_.size() - 1}) {
    size_t at = 0;
    while (at < grown.models().size() && grown.models()[at]->name < models_[i]->name) ++at;
    ASSERT_TRUE(grown.InsertModel(at, models_[i]).ok());
  }
  ExpectAsRebuilt(grown);
}

TEST_F(RecognizerIncremental, ExtendedModelAsRebuilt) {
  // One model with its first views, then all of them.
  const size_t k = 3;
  auto part = std::make_shared<sp::ObjectModel>(*models_[k]);
  part->views.resize(part->views.size() / 3);
  Models start = models_;
  start[k] = part;
  sp::Recognizer grown(config_);
  ASSERT_TRUE(grown.SetModels(start).ok());
  ASSERT_TRUE(grown.ExtendModel(k, models_[k]).ok());
  ExpectAsRebuilt(grown);
  // Not the same model: refused.
  EXPECT_FALSE(grown.ExtendModel(k, models_[k + 1]).ok());
}

}  // namespace

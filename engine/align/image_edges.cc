#include "engine/align/image_edges.h"

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "engine/core/check.h"

namespace limner {

void ImageEdgeOptions::Validate() const {
  LIMNER_CHECK(levels >= 1 && levels <= 6, "image edge levels must be in [1, 6]");
  LIMNER_CHECK(high_percentile > 0 && high_percentile < 1, "high_percentile must be in (0, 1)");
  LIMNER_CHECK(low_ratio > 0 && low_ratio <= 1, "low_ratio must be in (0, 1]");
  LIMNER_CHECK(min_high >= 0 && blur_sigma >= 0, "min_high and blur_sigma must be >= 0");
}

namespace {

// Canny thresholds from the distribution of the L2 gradient magnitude.
void AdaptiveCanny(const cv::Mat& gray, const ImageEdgeOptions& o, cv::Mat* edges) {
  cv::Mat blurred;
  if (o.blur_sigma > 0) {
    cv::GaussianBlur(gray, blurred, cv::Size(0, 0), o.blur_sigma);
  } else {
    blurred = gray;
  }
  cv::Mat dx, dy;
  cv::Sobel(blurred, dx, CV_16S, 1, 0, 3);
  cv::Sobel(blurred, dy, CV_16S, 0, 1, 3);
  // Histogram of |grad| in 4-unit bins up to 4096.
  constexpr int kBins = 1024;
  std::vector<int> hist(kBins, 0);
  int count = 0;
  for (int y = 0; y < dx.rows; y += 2) {
    const int16_t* a = dx.ptr<int16_t>(y);
    const int16_t* b = dy.ptr<int16_t>(y);
    for (int x = 0; x < dx.cols; x += 2) {
      const float m = std::sqrt(float(a[x]) * a[x] + float(b[x]) * b[x]);
      ++hist[std::min(kBins - 1, static_cast<int>(m / 4))];
      ++count;
    }
  }
  const int target = static_cast<int>(o.high_percentile * count);
  int acc = 0, bin = 0;
  for (; bin < kBins; ++bin) {
    acc += hist[bin];
    if (acc >= target) break;
  }
  const double high = std::max(o.min_high, 4.0 * (bin + 1));
  cv::Canny(dx, dy, *edges, o.low_ratio * high, high, true);
}

}  // namespace

void ImageEdgePyramid::Build(const ImageView& image, const ImageEdgeOptions& options) {
  options.Validate();
  LIMNER_CHECK(image.data != nullptr && image.width > 8 && image.height > 8, "empty image");
  const cv::Mat bgr(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.data),
                    image.step);
  cv::Mat gray;
  cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
  levels_.clear();
  for (int l = 0; l < options.levels; ++l) {
    if (l > 0) {
      if (gray.cols < 32 || gray.rows < 32) break;
      cv::Mat down;
      cv::pyrDown(gray, down);
      gray = down;
    }
    cv::Mat edges;
    AdaptiveCanny(gray, options, &edges);
    DistanceLevel level;
    level.width = gray.cols;
    level.height = gray.rows;
    level.scale = 1 << l;
    level.edge_pixels = cv::countNonZero(edges);
    level.dt.resize(static_cast<size_t>(gray.cols) * gray.rows);
    cv::Mat dt(gray.rows, gray.cols, CV_32F, level.dt.data());
    if (level.edge_pixels == 0) {
      dt.setTo(1e4f);
    } else {
      const cv::Mat non_edge = edges == 0;
      cv::Mat tmp;
      cv::distanceTransform(non_edge, tmp, cv::DIST_L2, cv::DIST_MASK_5, CV_32F);
      tmp.copyTo(dt);
    }
    levels_.push_back(std::move(level));
  }
}

}  // namespace limner

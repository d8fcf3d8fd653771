#include "engine/pipeline/image_file.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "engine/core/check.h"

namespace limner {

cv::Mat DecodeImageFile(const std::string& path, int flags) {
  try {
    return cv::imread(path, flags);
  } catch (const cv::Exception& e) {
    // OpenCV refuses, with an assertion, an image whose header declares
    // more than 2^30 pixels (CV_IO_MAX_IMAGE_PIXELS): bad input, not ours.
    if (e.err.find("CV_IO_MAX_IMAGE_PIXELS") != std::string::npos)
      LIMNER_THROW(path << ": the image declares more than 2^30 pixels");
    LIMNER_THROW(path << ": cannot decode image: " << e.err);
  }
}

}  // namespace limner

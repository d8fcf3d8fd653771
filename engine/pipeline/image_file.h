// Image files decoded with OpenCV, its failures as limner::Error.
#pragma once

#include <opencv2/core/mat.hpp>
#include <string>

namespace limner {

// cv::imread (flags as there) that throws limner::Error naming the file,
// never cv::Exception, on an image OpenCV refuses, such as one whose header
// declares more than 2^30 pixels. An empty result (not an image) is left to
// the caller.
cv::Mat DecodeImageFile(const std::string& path, int flags);

}  // namespace limner

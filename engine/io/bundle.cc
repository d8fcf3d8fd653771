#include "engine/io/bundle.h"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "engine/core/check.h"
#include "engine/io/camera_yaml.h"
#include "engine/io/pose_io.h"

namespace limner {
namespace {

namespace fs = std::filesystem;

// Images a little before the first or after the last trajectory sample (a
// camera that starts first, a SLAM that stops early) get the end segment's
// constant-velocity extrapolation; farther out is an error.
constexpr double kMaxExtrapolationS = 0.1;

bool IsFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

bool IsDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}

// The 1-based line of `path` whose field `field_index` (after comment
// stripping) equals `value`; 0 when not found. The parsers return entries
// without their line numbers, so errors found here re-locate them.
int FindLine(const std::string& path, size_t field_index, const std::string& value) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    std::istringstream fields(line);
    std::string field;
    for (size_t i = 0; fields >> field; ++i) {
      if (i == field_index) {
        if (i == 0 && number == 1 && field.compare(0, 3, "\xEF\xBB\xBF") == 0) field.erase(0, 3);
        if (field == value) return number;
        break;
      }
    }
  }
  return 0;
}

std::string Where(const std::string& path, int line) {
  return line > 0 ? path + ":" + std::to_string(line) : path;
}

std::string LowerExtension(const fs::path& p) {
  std::string ext = p.extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return ext;
}

std::string FindMap(const fs::path& dir) {
  std::vector<std::string> found;
  for (const char* name : {"map.ply", "map.pcd", "map.las"})
    if (IsFile(dir / name)) found.push_back((dir / name).string());
  if (found.size() > 1) {
    std::ostringstream list;
    for (size_t i = 0; i < found.size(); ++i) list << (i ? ", " : "") << found[i];
    LIMNER_THROW(dir.string() << ": several map files (" << list.str()
                              << "): keep exactly one of map.ply, map.pcd, map.las");
  }
  if (found.empty()) {
    if (IsFile(dir / "map.laz"))
      LIMNER_THROW((dir / "map.laz").string()
                   << ": LAZ (compressed LAS) is not supported: decompress it to map.las");
    LIMNER_THROW(dir.string() << ": no map file: expected one of map.ply, map.pcd, map.las");
  }
  return found.front();
}

void LoadCameras(const fs::path& dir, Bundle* bundle) {
  const fs::path single = dir / "camera.yaml";
  if (IsFile(single)) {
    Camera cam = ReadCameraYaml(single.string(), "");
    if (cam.name.empty()) cam.name = "camera";
    const std::string name = cam.name;
    bundle->cameras.emplace(name, std::move(cam));
  }
  const fs::path several = dir / "cameras";
  if (IsDir(several)) {
    std::vector<fs::path> files;
    std::error_code ec;
    for (const auto& entry : fs::directory_iterator(several, ec)) {
      const fs::path& p = entry.path();
      const std::string ext = LowerExtension(p);
      if (p.filename().string().front() == '.') continue;
      if ((ext == ".yaml" || ext == ".yml") && IsFile(p)) files.push_back(p);
    }
    if (ec) LIMNER_THROW(several.string() << ": cannot list directory: " << ec.message());
    std::sort(files.begin(), files.end());
    for (const fs::path& p : files) {
      const std::string name = p.stem().string();
      if (bundle->cameras.count(name))
        LIMNER_THROW(p.string() << ": camera '" << name
                                << "' is defined twice (also by camera.yaml or another "
                                << "cameras/ file)");
      bundle->cameras.emplace(name, ReadCameraYaml(p.string(), name));
    }
  }
  if (bundle->cameras.empty())
    LIMNER_THROW(dir.string() << ": no camera: expected camera.yaml or cameras/<name>.yaml");
}

// Checks the image file and resolves its camera. `listing` and `name_field`
// locate the line that named the image for error messages.
void ResolveImage(const Bundle& bundle, const fs::path& images_dir, const std::string& listing,
                  size_t name_field, const std::string& camera, BundleImage* image) {
  if (image->name.empty() || image->name == "." || image->name == ".." ||
      image->name.find('/') != std::string::npos || image->name.find('\\') != std::string::npos)
    LIMNER_THROW(Where(listing, FindLine(listing, name_field, image->name))
                 << ": image name '" << image->name << "' must be a plain file name in images/");
  const fs::path path = images_dir / image->name;
  if (!IsFile(path))
    LIMNER_THROW(Where(listing, FindLine(listing, name_field, image->name))
                 << ": image '" << image->name << "' not found (expected " << path.string() << ")");
  image->path = path.string();
  if (!camera.empty()) {
    if (!bundle.cameras.count(camera)) {
      std::ostringstream known;
      bool first = true;
      for (const auto& [name, cam] : bundle.cameras) {
        known << (first ? "" : ", ") << name;
        first = false;
      }
      LIMNER_THROW(Where(listing, FindLine(listing, name_field, image->name))
                   << ": image '" << image->name << "' names unknown camera '" << camera
                   << "' (known: " << known.str() << ")");
    }
    image->camera = camera;
  } else if (bundle.cameras.size() == 1) {
    image->camera = bundle.cameras.begin()->first;
  } else {
    LIMNER_THROW(Where(listing, FindLine(listing, name_field, image->name))
                 << ": image '" << image->name << "' does not name its camera, and the bundle has "
                 << bundle.cameras.size() << " cameras");
  }
}

}  // namespace

Bundle LoadBundle(const std::string& dir_string) {
  const fs::path dir(dir_string);
  if (!IsDir(dir)) LIMNER_THROW(dir_string << ": not a bundle directory");
  Bundle bundle;
  bundle.dir = dir_string;
  bundle.map_path = FindMap(dir);
  LoadCameras(dir, &bundle);

  const fs::path images_dir = dir / "images";
  if (!IsDir(images_dir)) LIMNER_THROW(images_dir.string() << ": missing images/ directory");

  const fs::path poses_path = dir / "image_poses.txt";
  const fs::path traj_path = dir / "trajectory.txt";
  const fs::path stamps_path = dir / "images.txt";
  const fs::path extrinsic_path = dir / "extrinsic.yaml";
  if (IsFile(poses_path)) {
    const std::string listing = poses_path.string();
    for (const NamedPose& pose : ReadImagePoses(listing)) {
      BundleImage image;
      image.name = pose.name;
      image.world_from_camera_coarse = pose.pose;
      ResolveImage(bundle, images_dir, listing, 0, "", &image);
      bundle.images.push_back(std::move(image));
    }
    if (bundle.images.empty()) LIMNER_THROW(listing << ": lists no images");
    return bundle;
  }

  std::vector<std::string> missing;
  for (const fs::path& p : {traj_path, stamps_path, extrinsic_path})
    if (!IsFile(p)) missing.push_back(p.filename().string());
  if (missing.size() == 3)
    LIMNER_THROW(dir_string << ": no poses: expected image_poses.txt, or trajectory.txt + "
                            << "images.txt + extrinsic.yaml");
  if (!missing.empty()) {
    std::ostringstream list;
    for (size_t i = 0; i < missing.size(); ++i) list << (i ? ", " : "") << missing[i];
    LIMNER_THROW(dir_string << ": no image_poses.txt, and the trajectory form is incomplete: "
                            << "missing " << list.str());
  }
  const std::vector<StampedPose> trajectory = ReadTrajectory(traj_path.string());
  if (trajectory.empty()) LIMNER_THROW(traj_path.string() << ": holds no poses");
  const Rigid3d sensor_from_camera = ReadExtrinsicYaml(extrinsic_path.string());
  const std::string listing = stamps_path.string();
  for (const ImageStamp& stamp : ReadImageStamps(listing)) {
    BundleImage image;
    image.name = stamp.name;
    image.timestamp = stamp.timestamp;
    ResolveImage(bundle, images_dir, listing, 1, stamp.camera, &image);
    Rigid3d world_from_sensor;
    try {
      world_from_sensor = InterpolateTrajectory(trajectory, stamp.timestamp, kMaxExtrapolationS);
    } catch (const Error& e) {
      LIMNER_THROW(Where(listing, FindLine(listing, 1, stamp.name))
                   << ": image '" << stamp.name << "': " << e.what() << " (" << traj_path.string()
                   << ")");
    }
    image.world_from_camera_coarse = world_from_sensor * sensor_from_camera;
    bundle.images.push_back(std::move(image));
  }
  if (bundle.images.empty()) LIMNER_THROW(listing << ": lists no images");
  return bundle;
}

}  // namespace limner

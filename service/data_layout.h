// Where the daemon keeps what under --data: the one place that spells its
// on-disk layout (each session's tile store has its own, storage/store_layout.h).
//
//   DATA/catalog.sqlite  DATA/limnerd.lock
//   DATA/sessions/SID/   map.{ply,pcd,las} (map.previous during a replacement)
//                        cameras/NAME.yaml  images/FILE  trajectory.txt
//                        extrinsic.yaml  uploads/ (bodies being received)
//                        store/ (the tile store)
//                        runs/N/  manifest.json  img-K.cand  joint-K.cand
//                                 colored.{ply,pcd,las}  report.json
#pragma once

#include <cstdint>
#include <string>

namespace limner::service {

class RunLayout {
 public:
  explicit RunLayout(std::string dir) : dir_(std::move(dir)) {}
  const std::string& dir() const { return dir_; }
  std::string manifest() const { return dir_ + "/manifest.json"; }
  std::string report() const { return dir_ + "/report.json"; }
  // format: ply, pcd or las.
  std::string colored(const std::string& format) const { return dir_ + "/colored." + format; }

 private:
  std::string dir_;
};

class SessionLayout {
 public:
  explicit SessionLayout(std::string dir) : dir_(std::move(dir)) {}
  const std::string& dir() const { return dir_; }
  // format: ply, pcd or las.
  std::string map(const std::string& format) const { return dir_ + "/map." + format; }
  std::string map_previous() const { return dir_ + "/map.previous"; }
  std::string cameras_dir() const { return dir_ + "/cameras"; }
  std::string camera(const std::string& name) const { return cameras_dir() + "/" + name + ".yaml"; }
  std::string images_dir() const { return dir_ + "/images"; }
  std::string image(const std::string& filename) const { return images_dir() + "/" + filename; }
  std::string trajectory() const { return dir_ + "/trajectory.txt"; }
  std::string extrinsic() const { return dir_ + "/extrinsic.yaml"; }
  std::string uploads_dir() const { return dir_ + "/uploads"; }
  std::string store() const { return dir_ + "/store"; }
  std::string runs_dir() const { return dir_ + "/runs"; }
  RunLayout run(int64_t run) const { return RunLayout(runs_dir() + "/" + std::to_string(run)); }

 private:
  std::string dir_;
};

class DataLayout {
 public:
  explicit DataLayout(std::string dir) : dir_(std::move(dir)) {}
  const std::string& dir() const { return dir_; }
  std::string catalog() const { return dir_ + "/catalog.sqlite"; }
  std::string lock() const { return dir_ + "/limnerd.lock"; }
  std::string sessions_dir() const { return dir_ + "/sessions"; }
  SessionLayout session(const std::string& sid) const {
    return SessionLayout(sessions_dir() + "/" + sid);
  }

 private:
  std::string dir_;
};

}  // namespace limner::service

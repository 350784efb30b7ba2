// A fresh directory under the system temp dir (mkdtemp), removed with
// everything in it when the object goes out of scope. For tests.
#pragma once

#include <stdlib.h>

#include <filesystem>
#include <string>
#include <system_error>

namespace scenekb::testing {

class TempDir {
 public:
  explicit TempDir(const std::string& prefix = "scenekb_test") {
    std::string tmpl =
        (std::filesystem::temp_directory_path() / (prefix + "_XXXXXX")).string();
    path_ = mkdtemp(tmpl.data());
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

}  // namespace scenekb::testing

// Command-line parsing shared by the perception tools (scenekb-train, -eval,
// -segment, -render), with the exit convention of every scenekb tool:
// 0 ok, 1 false or failed, 2 usage or error. CLI11's own codes (105-109 for
// parse errors) become 2. (Header-only; a candidate for scenekb::common.)
#pragma once

#include <CLI/CLI.hpp>

namespace scenekb::tools {

// Parses argv into `app`. Returns -1 to go on, else the code to exit with
// (0 after --help, 2 for a usage error, whose message CLI11 has printed).
inline int ParseCommandLine(CLI::App& app, int argc, char** argv) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  return -1;
}

}  // namespace scenekb::tools

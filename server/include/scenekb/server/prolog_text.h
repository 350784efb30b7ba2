// Loading Prolog source embedded in a C++ binary.
#pragma once

#include <string>

#include "scenekb/status.h"

namespace scenekb::server {

// load_files(Name, [stream(S), silent(true)]) from `text`. Must be called
// from a thread with a Prolog engine. Errors carry Prolog's message.
Status LoadPrologText(const std::string& name, const std::string& text);

}  // namespace scenekb::server

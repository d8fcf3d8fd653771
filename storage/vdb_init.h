// openvdb::initialize() registers grid types; it must run once before any
// grid is created or read, from whichever store module gets there first.
#pragma once

namespace limner::storage {
void EnsureOpenVdbInitialized();
}  // namespace limner::storage

// The tile store arrives with the out-of-core issue; this records the
// catalog schema version the code expects so the target exists and links.
namespace limner::storage {
int SchemaVersion() { return 1; }
}  // namespace limner::storage

# SPDX-License-Identifier: MIT
# Sourced by the *_export_check.sh scripts (Blender, three.js, Assimp): write_export_cases TEST_IO
# makes $tmp (removed on exit), has samor_test_io's hidden case [write_exports] write the cases of
# tests/io/export_cases.hpp into it (NAME.bvh, NAME.intended.json, names.txt), and fills the
# array `names`; exits 1 when that fails or writes nothing.
write_export_cases() {
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  SAMOR_EXPORT_DIR="$tmp" "$1" "[write_exports]" >"$tmp/export.log" 2>&1 ||
    { echo "writing the export cases failed:" >&2; cat "$tmp/export.log" >&2; exit 1; }
  mapfile -t names <"$tmp/names.txt"
  ((${#names[@]})) || { echo "the exporter wrote no cases" >&2; exit 1; }
}

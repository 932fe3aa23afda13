#!/usr/bin/env bash
# Builds dist/<id>-<version>.zip and validates it with Blender's own extension CLI
# (the blender_ext.py script inside the bpy wheel, run by the venv's Python 3.11).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash tools/setup.sh
scripts=".venv/lib/python3.11/site-packages/bpy/5.0/scripts"
blender_ext="$scripts/addons_core/bl_pkg/cli/blender_ext.py"
valid_tags="$scripts/modules/_bpy_internal/extensions/tags.py"
id=$(sed -n 's/^id *= *"\(.*\)".*/\1/p' blender_manifest.toml)
version=$(sed -n 's/^version *= *"\(.*\)".*/\1/p' blender_manifest.toml)
zip="dist/$id-$version.zip"
mkdir -p dist
rm -f "$zip"
.venv/bin/python "$blender_ext" build --source-dir . --output-dir dist --valid-tags="$valid_tags"
.venv/bin/python "$blender_ext" validate --valid-tags="$valid_tags" "$zip"
echo "built $zip"

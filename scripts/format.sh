#!/usr/bin/env bash
# Lays out every C++ file of the project with .clang-format (clang-format 14, Debian 12's).
#   bash scripts/format.sh           rewrite the files in place
#   bash scripts/format.sh --check   change nothing; fail, naming each file and line, if any
#                                    file is not laid out (the suite's format_check test)
set -euo pipefail
cd "$(dirname "$0")/.."
tool="$(command -v clang-format-14 || command -v clang-format || true)"
if [[ -z "$tool" ]]; then
  echo "format: clang-format 14 is missing (Debian 12: apt-get install clang-format)" >&2
  exit 1
fi
if ! "$tool" --version | grep -q 'version 14\.'; then
  echo "format: $("$tool" --version) is not clang-format 14; other versions lay code out differently" >&2
  exit 1
fi
dirs=()
for d in control hardware db rt server tests; do [[ -d "$d" ]] && dirs+=("$d"); done
mapfile -t files < <(find "${dirs[@]}" -path tests/browser -prune -o \( -name '*.cpp' -o -name '*.hpp' \) -print | sort)
if [[ "${1:-}" == "--check" ]]; then
  "$tool" --dry-run --Werror "${files[@]}"
  echo "format: ${#files[@]} files laid out as .clang-format says"
else
  "$tool" -i "${files[@]}"
fi

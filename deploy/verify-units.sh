#!/usr/bin/env bash
# Checks every unit with `systemd-analyze verify` and prints each service's
# `systemd-analyze security` exposure (0 is best, 10 worst). The units name
# /usr/local/bin/, where install.sh puts the binaries; the check runs on
# copies that name the binaries in BIN_DIR (default target/debug) instead,
# so it needs a build but no install.
set -euo pipefail
cd "$(dirname "$0")/.."
bin_dir=$(realpath "${1:-target/debug}")
if ! command -v systemd-analyze >/dev/null; then
  echo "verify-units.sh: systemd-analyze is needed (Debian: package systemd)" >&2
  exit 1
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for unit in deploy/systemd/*; do
  sed "s#/usr/local/bin/#$bin_dir/#" "$unit" > "$work/$(basename "$unit")"
done
# verify exits 0 on an unknown key or a bad value, with a warning: any
# output at all is a failure here.
if ! out=$(systemd-analyze verify --man=no "$work"/detangle.target "$work"/detangle-*.service 2>&1) \
  || [ -n "$out" ]; then
  printf '%s\n' "${out//$work\//}" >&2
  echo "verify-units.sh: the units above need fixing" >&2
  exit 1
fi
echo "systemd-analyze verify: every unit is valid"
for unit in "$work"/detangle-*.service; do
  score=$(systemd-analyze security --offline=true --no-pager "$unit" | tail -n 1 | sed 's/.*: //')
  printf '%-28s %s\n' "$(basename "$unit")" "$score"
done

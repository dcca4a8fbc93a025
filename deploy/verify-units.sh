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
  echo "verify-units.sh: systemd-analyze is not on this machine; units NOT verified" >&2
  exit 0
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for unit in deploy/systemd/*; do
  sed "s#/usr/local/bin/#$bin_dir/#" "$unit" > "$work/$(basename "$unit")"
done
systemd-analyze verify --man=no "$work"/detangle.target "$work"/detangle-*.service
echo "systemd-analyze verify: every unit is valid"
for unit in "$work"/detangle-*.service; do
  score=$(systemd-analyze security --offline=true --no-pager "$unit" | tail -n 1 | sed 's/.*: //')
  printf '%-28s %s\n' "$(basename "$unit")" "$score"
done

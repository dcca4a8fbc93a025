#!/usr/bin/env bash
# Installs detangle on a robot PC: the release binaries, the default
# configuration in /etc/detangle/ (kept if one is there), the systemd units,
# the udev rules, and the system user and group `detangle`. Run it again
# after an update: it leaves the machine as one run would.
#
#   sudo deploy/install.sh
#
# Build first as yourself (`cargo build --release --bins`): as root, sudo
# usually cannot find cargo, and a root build leaves root's files in
# target/. DETANGLE_BIN_DIR=dir takes binaries from elsewhere;
# DESTDIR=/some/root installs into a staging tree instead (no user, no
# systemctl, no udevadm).
set -euo pipefail
cd "$(dirname "$0")/.."
DESTDIR=${DESTDIR:-}
bin_dir=${DETANGLE_BIN_DIR:-}
services=(sensor camera controller arm watchdog recorder live)

if [ -z "$bin_dir" ]; then
  bin_dir=target/release
  if [ "$(id -u)" -ne 0 ]; then cargo build --release --bins; fi
fi
for name in detangle "${services[@]/#/detangle-}"; do
  [ -x "$bin_dir/$name" ] || {
    echo "install.sh: $bin_dir/$name is missing: run \`cargo build --release --bins\` as yourself first" >&2
    exit 1
  }
done

if [ -z "$DESTDIR" ] && ! getent passwd detangle >/dev/null; then
  useradd --system --user-group --no-create-home --home-dir /var/lib/detangle \
    --shell /usr/sbin/nologin --comment "detangle services" detangle
fi

install -d "$DESTDIR/usr/local/bin" "$DESTDIR/etc/detangle" "$DESTDIR/etc/systemd/system" \
  "$DESTDIR/etc/udev/rules.d" "$DESTDIR/usr/local/share/doc/detangle"
install -m 0755 "$bin_dir/detangle" "$DESTDIR/usr/local/bin/detangle"
for name in "${services[@]}"; do
  install -m 0755 "$bin_dir/detangle-$name" "$DESTDIR/usr/local/bin/detangle-$name"
done

# The configuration: the defaults with the robot PC's paths, written once;
# an operator's edits (devices, calibration) survive every later install.
config="$DESTDIR/etc/detangle/detangle.toml"
if [ ! -e "$config" ]; then
  sed -e 's#^root_path = .*#root_path = "/run/detangle/iceoryx2/"#' \
      -e 's#^port = "/tmp/detangle/loadcell"#port = "/dev/detangle-loadcell"#' \
      -e 's#^port = "/tmp/detangle/arm"#port = "/dev/detangle-arm"#' \
      -e 's#^dir = "/tmp/detangle/sessions"#dir = "/var/lib/detangle/sessions"#' \
      -e 's#^source = "synthetic"#source = "webcam"#' \
      -e 's#^path = ""#path = "/dev/detangle-camera"#' \
      deploy/detangle.toml > "$config.new"
  mv "$config.new" "$config"
fi
chmod 0640 "$config"
[ -n "$DESTDIR" ] || chgrp detangle "$config"
devices="$DESTDIR/etc/detangle/devices.conf"
[ -e "$devices" ] || install -m 0644 deploy/devices.conf "$devices"

# The udev rules, with the ids from devices.conf, and each device's serial
# number where it is set (two devices with the same ids).
# shellcheck source=devices.conf
. "$devices"
serial_match() { # NAME VALUE: the rule's serial-number match, or nothing
  case "$2" in
    "") ;;
    *[!A-Za-z0-9._-]*)
      echo "install.sh: $1=\"$2\" in $devices: a serial number is letters, digits, '.', '_' and '-'" >&2
      exit 1 ;;
    *) printf ', ATTRS{serial}=="%s"' "$2" ;;
  esac
}
loadcell_serial=$(serial_match LOADCELL_SERIAL "${LOADCELL_SERIAL:-}")
arm_serial=$(serial_match ARM_SERIAL "${ARM_SERIAL:-}")
camera_serial=$(serial_match CAMERA_SERIAL "${CAMERA_SERIAL:-}")
sed -e "s/@LOADCELL_VENDOR@/$LOADCELL_VENDOR/" -e "s/@LOADCELL_PRODUCT@/$LOADCELL_PRODUCT/" \
    -e "s/@ARM_VENDOR@/$ARM_VENDOR/" -e "s/@ARM_PRODUCT@/$ARM_PRODUCT/" \
    -e "s/@CAMERA_VENDOR@/$CAMERA_VENDOR/" -e "s/@CAMERA_PRODUCT@/$CAMERA_PRODUCT/" \
    -e "s/@LOADCELL_SERIAL@/$loadcell_serial/" -e "s/@ARM_SERIAL@/$arm_serial/" \
    -e "s/@CAMERA_SERIAL@/$camera_serial/" \
    deploy/udev/99-detangle.rules.in > "$DESTDIR/etc/udev/rules.d/99-detangle.rules"
chmod 0644 "$DESTDIR/etc/udev/rules.d/99-detangle.rules"

# Members of group detangle may run `detangle status` as the services' user
# (the channels are that user's alone; see deploy/detangle.sudoers).
install -d "$DESTDIR/etc/sudoers.d"
install -m 0440 deploy/detangle.sudoers "$DESTDIR/etc/sudoers.d/detangle"
if [ -z "$DESTDIR" ] && command -v visudo >/dev/null; then
  visudo -cqf /etc/sudoers.d/detangle
fi

install -m 0644 deploy/systemd/detangle.target deploy/systemd/detangle-*.service \
  "$DESTDIR/etc/systemd/system/"
install -m 0644 README.md "$DESTDIR/usr/local/share/doc/detangle/README.md"
install -d -m 0755 "$DESTDIR/usr/local/share/doc/detangle/docs"
install -m 0644 docs/*.md "$DESTDIR/usr/local/share/doc/detangle/docs/"

if [ -z "$DESTDIR" ]; then
  if [ -d /run/systemd/system ]; then
    systemctl daemon-reload
    systemctl enable detangle.target "${services[@]/#/detangle-}"
    # An update takes effect now where detangle runs (PartOf= carries the
    # restart to every service); nothing starts where it does not.
    systemctl try-restart detangle.target
  fi
  if command -v udevadm >/dev/null; then
    udevadm control --reload && udevadm trigger --subsystem-match=tty --subsystem-match=video4linux || true
  fi
fi
echo "detangle installed${DESTDIR:+ into $DESTDIR}; start it with: systemctl start detangle.target"

#!/usr/bin/env bash
# Removes what install.sh installed: it stops the services, and removes the
# units, the udev rules, the binaries and the documentation. The
# configuration in /etc/detangle/ and the recordings in /var/lib/detangle/
# stay unless --purge is given, which removes them and the user too.
#
#   sudo deploy/uninstall.sh [--purge]
set -euo pipefail
DESTDIR=${DESTDIR:-}
purge=no
[ "${1:-}" = "--purge" ] && purge=yes
services=(sensor camera controller arm watchdog recorder live)
units=(detangle.target "${services[@]/#/detangle-}")

if [ -z "$DESTDIR" ] && [ -d /run/systemd/system ]; then
  systemctl disable --now "${units[@]}" 2>/dev/null || true
fi
for unit in detangle.target "${services[@]/#/detangle-}"; do
  case $unit in *.target) ;; *) unit=$unit.service ;; esac
  rm -f "$DESTDIR/etc/systemd/system/$unit"
done
rm -f "$DESTDIR/etc/udev/rules.d/99-detangle.rules" "$DESTDIR/usr/local/bin/detangle" \
  "$DESTDIR/etc/sudoers.d/detangle"
for name in "${services[@]}"; do rm -f "$DESTDIR/usr/local/bin/detangle-$name"; done
rm -rf "$DESTDIR/usr/local/share/doc/detangle"
if [ "$purge" = yes ]; then
  rm -rf "$DESTDIR/etc/detangle" "$DESTDIR/var/lib/detangle" "$DESTDIR/run/detangle"
  # The channels' shared memory (ipc.prefix "detangle_"), owned by the
  # user about to go: a new user of the same name would be refused it.
  [ -n "$DESTDIR" ] || rm -f /dev/shm/detangle_*
  if [ -z "$DESTDIR" ] && getent passwd detangle >/dev/null; then userdel detangle; fi
fi
if [ -z "$DESTDIR" ]; then
  [ -d /run/systemd/system ] && systemctl daemon-reload
  command -v udevadm >/dev/null && udevadm control --reload || true
fi
echo "detangle removed${DESTDIR:+ from $DESTDIR}$([ "$purge" = yes ] && echo ', with its configuration, recordings and user')"

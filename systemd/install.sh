#!/usr/bin/env bash
# Install (or uninstall) the vpigeon rig daemon as a systemd service.
#
#   systemd/install.sh [--prefix DIR] [--venv DIR] [--config FILE]
#                      [--vid HEX --pid HEX [--serial S]] [--no-reload] [--no-user]
#   systemd/install.sh --uninstall [--purge] [--prefix DIR]
#
# Idempotent: running it twice leaves the same files. --prefix installs into a
# staging root (for tests or packaging); with a prefix other than / it neither
# creates the user nor reloads systemd/udev. An existing rig config is never
# overwritten. --uninstall removes the unit and udev rules; --purge also removes
# the config directory. Session logs in /var/lib/vpigeon are never removed.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
prefix=/
venv="$repo/.venv"
config=/etc/vpigeon/rig.toml
vid=2341 pid=0043 serial=""
reload=1 make_user=1 uninstall=0 purge=0

die() { echo "install.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix=${2:?--prefix needs a directory}; shift 2 ;;
    --venv) venv=${2:?--venv needs a directory}; shift 2 ;;
    --config) config=${2:?--config needs a file}; shift 2 ;;
    --vid) vid=${2:?--vid needs 4 hex digits}; shift 2 ;;
    --pid) pid=${2:?--pid needs 4 hex digits}; shift 2 ;;
    --serial) serial=${2:?--serial needs a value}; shift 2 ;;
    --no-reload) reload=0; shift ;;
    --no-user) make_user=0; shift ;;
    --uninstall) uninstall=1; shift ;;
    --purge) purge=1; shift ;;
    -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) die "unknown option $1 (see --help)" ;;
  esac
done
[[ $vid =~ ^[0-9a-fA-F]{4}$ ]] || die "--vid must be 4 hex digits, got '$vid'"
[[ $pid =~ ^[0-9a-fA-F]{4}$ ]] || die "--pid must be 4 hex digits, got '$pid'"
[[ $serial =~ ^[A-Za-z0-9._-]*$ ]] || die "--serial may hold letters, digits, '.', '_' and '-' only"
if [ "$prefix" != / ]; then reload=0; make_user=0; fi
root=${prefix%/}
unit="$root/etc/systemd/system/vpigeon.service"
rules="$root/etc/udev/rules.d/99-vpigeon.rules"
confdir="$root$(dirname "$config")"

reload_system() {
  [ "$reload" = 1 ] || return 0
  command -v systemctl >/dev/null && systemctl daemon-reload || true
  command -v udevadm >/dev/null && udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
}

if [ "$uninstall" = 1 ]; then
  [ "$reload" = 1 ] && command -v systemctl >/dev/null && systemctl disable --now vpigeon.service 2>/dev/null || true
  rm -f "$unit" "$rules"
  [ "$purge" = 1 ] && rm -rf "$confdir"
  reload_system
  echo "vpigeon: uninstalled from $prefix"
  exit 0
fi

[ -x "$venv/bin/vpigeon" ] || die "no vpigeon in $venv (run 'make demo' or 'make test' first, or pass --venv)"
install -d -m 0755 "$(dirname "$unit")" "$(dirname "$rules")" "$confdir"
sed -e "s#@PREFIX@#$repo#g; s#@VENV@#$venv#g; s#@CONFIG@#$config#g; s#@DOCDIR@#$repo#g" \
  "$repo/systemd/vpigeon.service" > "$unit.tmp" && mv "$unit.tmp" "$unit"
chmod 0644 "$unit"
serial_tty="" serial_usb=""
if [ -n "$serial" ]; then serial_tty=", ATTRS{serial}==\"$serial\""; serial_usb=", ATTR{serial}==\"$serial\""; fi
sed -e "s#@VID@#${vid,,}#g; s#@PID@#${pid,,}#g; s#@SERIAL_MATCH@#$serial_tty#; s#@SERIAL_MATCH_USB@#$serial_usb#" \
  "$repo/systemd/99-vpigeon.rules" > "$rules.tmp" && mv "$rules.tmp" "$rules"
chmod 0644 "$rules"
if [ ! -e "$root$config" ]; then
  # the rig's real-time layout (controller/realtime.py): loop thread SCHED_FIFO 50, the others below it
  sed -e 's|^fifo_priority = 0 .*|fifo_priority = 50          # loop thread; render 45, content 40, sync 30, log 20|' \
    "$repo/docs/example-rig.toml" > "$root$config.tmp" && mv "$root$config.tmp" "$root$config"
  chmod 0640 "$root$config"
  echo "vpigeon: wrote a starting config to $root$config (edit it for this rig)"
fi
if [ "$make_user" = 1 ] && ! id vpigeon >/dev/null 2>&1; then
  useradd --system --home-dir /var/lib/vpigeon --no-create-home --shell /usr/sbin/nologin \
    --groups dialout,video vpigeon
fi
[ "$prefix" = / ] && id vpigeon >/dev/null 2>&1 && chgrp vpigeon "$config" || true
reload_system
echo "vpigeon: installed $unit and $rules"
echo "next: systemctl enable --now vpigeon.service; journalctl -u vpigeon -f"

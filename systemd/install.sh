#!/usr/bin/env bash
# Install (or uninstall) the vpigeon rig daemon as a systemd service.
#
#   systemd/install.sh [--prefix DIR] [--venv DIR] [--config FILE]
#                      [--vid HEX --pid HEX [--serial S]] [--sync-driver acm|ftdi|usb]
#                      [--no-reload] [--no-user]
#                      [--monitor M] [--x-display :N] [--x-server PATH] [--x-args ARGS]
#                      [--vt N] [--x-auth FILE] [--no-x-server] [--allow-hidden-paths]
#   systemd/install.sh --uninstall [--purge] [--prefix DIR]
#
# Idempotent: running it twice leaves the same files. --prefix installs into a
# staging root (for tests or packaging); with a prefix other than / it neither
# creates the user nor reloads systemd/udev. An existing rig config is never
# overwritten; a new one shows the bird fullscreen on monitor M (`vpigeon display
# list`; default 0). Display: vpigeon-x.service runs a bare X server (--x-server,
# default Xorg, with --x-args, default "vt7 -novtswitch") on --x-display (:0) with
# a cookie in --x-auth; vpigeon.service is ordered after it. --no-x-server skips
# it (you run the X server; DISPLAY/XAUTHORITY as given). The venv (and the
# package it runs) must not be under /home, /root, /run/user or /tmp: the unit's
# sandbox hides those (--allow-hidden-paths: stage anyway, for tests).
# --sync-driver names the sync device's driver (acm: CDC-ACM, /dev/ttyACM*, the
# default, for Arduino-type boards; ftdi: /dev/ttyUSB*; usb: raw USB for usb://
# URLs): the unit allows that device class only, and the udev rule gives the
# device matching --vid/--pid/--serial alone to group vpigeon.
# --uninstall removes the units and udev rules; --purge also removes the config
# directory. Session logs in /var/lib/vpigeon are never removed.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
prefix=/
venv="$repo/.venv"
config=/etc/vpigeon/rig.toml
vid=2341 pid=0043 serial="" sync_driver=acm
reload=1 make_user=1 uninstall=0 purge=0
monitor=0 xdisplay=:0 xserver="" xargs="" vt=7 xauth=/run/vpigeon-x/Xauthority xunit=1 allow_hidden=0

die() { echo "install.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix=${2:?--prefix needs a directory}; shift 2 ;;
    --venv) venv=${2:?--venv needs a directory}; shift 2 ;;
    --config) config=${2:?--config needs a file}; shift 2 ;;
    --vid) vid=${2:?--vid needs 4 hex digits}; shift 2 ;;
    --pid) pid=${2:?--pid needs 4 hex digits}; shift 2 ;;
    --serial) serial=${2:?--serial needs a value}; shift 2 ;;
    --sync-driver) sync_driver=${2:?--sync-driver needs acm, ftdi or usb}; shift 2 ;;
    --no-reload) reload=0; shift ;;
    --no-user) make_user=0; shift ;;
    --uninstall) uninstall=1; shift ;;
    --purge) purge=1; shift ;;
    --monitor) monitor=${2?--monitor needs an index or a name}; shift 2 ;;
    --x-display) xdisplay=${2:?--x-display needs a display like :0}; shift 2 ;;
    --x-server) xserver=${2:?--x-server needs the X server program}; shift 2 ;;
    --x-args) xargs=${2?--x-args needs the X server options}; shift 2 ;;
    --vt) vt=${2:?--vt needs a number}; shift 2 ;;
    --x-auth) xauth=${2:?--x-auth needs a file}; shift 2 ;;
    --no-x-server) xunit=0; shift ;;
    --allow-hidden-paths) allow_hidden=1; shift ;;
    -h|--help) sed -n '2,26p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) die "unknown option $1 (see --help)" ;;
  esac
done
[[ $vid =~ ^[0-9a-fA-F]{4}$ ]] || die "--vid must be 4 hex digits, got '$vid'"
[[ $pid =~ ^[0-9a-fA-F]{4}$ ]] || die "--pid must be 4 hex digits, got '$pid'"
[[ $serial =~ ^[A-Za-z0-9._-]*$ ]] || die "--serial may hold letters, digits, '.', '_' and '-' only"
case "$sync_driver" in
  acm) sync_class=char-ttyACM ;; ftdi) sync_class=char-ttyUSB ;; usb) sync_class=char-usb_device ;;
  *) die "--sync-driver must be acm, ftdi or usb, got '$sync_driver'" ;;
esac
venv=$(realpath -m "$venv")
[[ $xdisplay =~ ^:[0-9]+$ ]] || die "--x-display must be like :0, got '$xdisplay'"
[[ $vt =~ ^[0-9]+$ ]] || die "--vt must be a number, got '$vt'"
[[ $monitor =~ ^[A-Za-z0-9:./_\ -]*$ ]] || die "--monitor may hold letters, digits, ' ', ':', '.', '/', '_' and '-' only"
[[ $xauth = /* ]] || die "--x-auth must be an absolute path, got '$xauth'"
if [ "$prefix" != / ]; then reload=0; make_user=0; fi
root=${prefix%/}
unit="$root/etc/systemd/system/vpigeon.service"
xunit_file="$root/etc/systemd/system/vpigeon-x.service"
rules="$root/etc/udev/rules.d/99-vpigeon.rules"
confdir="$root$(dirname "$config")"

reload_system() {
  [ "$reload" = 1 ] || return 0
  command -v systemctl >/dev/null && systemctl daemon-reload || true
  command -v udevadm >/dev/null && udevadm control --reload-rules && udevadm trigger --subsystem-match=tty || true
}

if [ "$uninstall" = 1 ]; then
  [ "$reload" = 1 ] && command -v systemctl >/dev/null && systemctl disable --now vpigeon.service 2>/dev/null || true
  [ "$reload" = 1 ] && command -v systemctl >/dev/null && systemctl disable --now vpigeon-x.service 2>/dev/null || true
  rm -f "$unit" "$xunit_file" "$rules"
  [ "$purge" = 1 ] && rm -rf "$confdir"
  reload_system
  echo "vpigeon: uninstalled from $prefix"
  exit 0
fi

[ -x "$venv/bin/vpigeon" ] || die "no vpigeon in $venv (run 'make demo' or 'make test' first, or pass --venv)"
# ProtectHome=yes and PrivateTmp=yes hide these from the service: its ExecStart would not start
hidden() { case "$(realpath -m "$1")" in /home|/home/*|/root|/root/*|/run/user/*|/tmp/*|/var/tmp/*) return 0 ;; esac; return 1; }
package=$("$venv/bin/python" -c 'import os, vpigeon; print(os.path.dirname(os.path.dirname(os.path.realpath(vpigeon.__file__))))')
for path in "$venv" "$package" "$config"; do
  if hidden "$path" && [ "$allow_hidden" = 0 ]; then
    die "$path is under /home, /root, /run/user or /tmp, which the service's sandbox hides (ProtectHome=yes, PrivateTmp=yes).
hint: install the rig where the service can read it, e.g. python3 -m venv /opt/vpigeon && /opt/vpigeon/bin/pip install $repo, then pass --venv /opt/vpigeon (and keep --config under /etc)"
  fi
done
groups="video"
getent group render >/dev/null 2>&1 && groups="$groups render"  # DRM render nodes (Ubuntu, Debian)
if [ "$xunit" = 1 ]; then
  if [ -z "$xserver" ]; then
    xserver=$(command -v Xorg || echo /usr/lib/xorg/Xorg)
    [ -x "$xserver" ] || echo "vpigeon: warning: no Xorg found; install it (apt-get install xserver-xorg-core xserver-xorg-video-all) before starting vpigeon-x.service, or pass --x-server" >&2
  fi
  [ -n "$xargs" ] || xargs="vt$vt -novtswitch"
fi
install -d -m 0755 "$(dirname "$unit")" "$(dirname "$rules")" "$confdir"
xmark=$([ "$xunit" = 1 ] && echo "" || echo "# (--no-x-server) ")
sed -e "s#@PREFIX@#$repo#g; s#@VENV@#$venv#g; s#@CONFIG@#$config#g; s#@DOCDIR@#$repo#g" \
    -e "s#@GROUPS@#$groups#g; s#@SYNC_CLASS@#$sync_class#g; s#@XDISPLAY@#$xdisplay#g; s#@XAUTH@#$xauth#g; s|^@X@|$xmark|" \
  "$repo/systemd/vpigeon.service" > "$unit.tmp" && mv "$unit.tmp" "$unit"
chmod 0644 "$unit"
if [ "$xunit" = 1 ]; then
  sed -e "s#@VENV@#$venv#g; s#@DOCDIR@#$repo#g; s#@XDISPLAY@#$xdisplay#g; s#@XAUTH@#$xauth#g" \
      -e "s#@XSERVER@#$xserver#g; s#@XARGS@#$xargs#g; s#@VT@#$vt#g" \
    "$repo/systemd/vpigeon-x.service" > "$xunit_file.tmp" && mv "$xunit_file.tmp" "$xunit_file"
  chmod 0644 "$xunit_file"
else
  rm -f "$xunit_file"
fi
serial_tty="" serial_usb=""
if [ -n "$serial" ]; then serial_tty=", ATTRS{serial}==\"$serial\""; serial_usb=", ATTR{serial}==\"$serial\""; fi
sed -e "s#@VID@#${vid,,}#g; s#@PID@#${pid,,}#g; s#@SERIAL_MATCH@#$serial_tty#; s#@SERIAL_MATCH_USB@#$serial_usb#" \
  "$repo/systemd/99-vpigeon.rules" > "$rules.tmp" && mv "$rules.tmp" "$rules"
chmod 0644 "$rules"
if [ ! -e "$root$config" ]; then
  # the rig's real-time layout (controller/realtime.py): loop thread SCHED_FIFO 50, the others below it
  sed -e 's|^fifo_priority = 0 .*|fifo_priority = 50          # the loop thread; the rest by role (docs/rig.md)|' \
      -e 's|^target = "headless" .*|target = "window"           # fullscreen on display.monitor (vpigeon-x.service)|' \
      -e "s|^monitor = \"\" .*|monitor = \"$monitor\"              # \`vpigeon display list\` (as user vpigeon, DISPLAY=$xdisplay)|" \
    "$repo/docs/example-rig.toml" > "$root$config.tmp" && mv "$root$config.tmp" "$root$config"
  chmod 0640 "$root$config"
  echo "vpigeon: wrote a starting config to $root$config (edit it for this rig)"
fi
if [ "$make_user" = 1 ] && ! id vpigeon >/dev/null 2>&1; then
  useradd --system --user-group --home-dir /var/lib/vpigeon --no-create-home --shell /usr/sbin/nologin \
    --groups "${groups// /,}" vpigeon
fi
[ "$prefix" = / ] && id vpigeon >/dev/null 2>&1 && chgrp vpigeon "$config" || true
reload_system
if [ "$xunit" = 1 ]; then
  echo "vpigeon: installed $unit, $xunit_file and $rules"
  echo "next: systemctl enable --now vpigeon-x.service vpigeon.service; journalctl -u vpigeon -f"
else
  echo "vpigeon: installed $unit and $rules (no X server unit: DISPLAY=$xdisplay XAUTHORITY=$xauth)"
  echo "next: systemctl enable --now vpigeon.service; journalctl -u vpigeon -f"
fi

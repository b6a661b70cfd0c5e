#!/usr/bin/env bash
# make pi-check: the robot's install, as docs/hardware.md gives it, proven on arm64.
#
# Builds (once, then cached) an arm64 Debian bookworm root, the base of Raspberry Pi OS 64-bit,
# with Python 3.11, using debootstrap and qemu-user-static from Debian's packages; installs this
# checkout's committed tree there with pip as the docs say, and then, under emulation:
# dqnbot bridge --check (gpiozero's mock pins: refused, pointing to --fake-hardware; then with
# --fake-hardware), the runtime's decision time, and dqnbot run with models/fast.onnx driving
# dqnbot sim on the host over loopback for 200 decisions, scored with dqnbot score.
# Emulated speed is not a Pi's speed. Needs root (chroot, binfmt_misc).
set -euo pipefail
cd "$(dirname "$0")/.."
root=${PI_ROOT:-$HOME/.cache/dqnbot/pi-root-bookworm-arm64}
host_bin=.venv/bin
port=${PI_CHECK_PORT:-7481}
say() { printf 'pi-check: %s\n' "$*"; }

if ! command -v qemu-aarch64-static >/dev/null || ! command -v debootstrap >/dev/null; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq qemu-user-static debootstrap binfmt-support >/dev/null
fi
[ -e /proc/sys/fs/binfmt_misc/register ] || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
[ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] || update-binfmts --enable qemu-aarch64

if [ ! -e "$root/.dqnbot-root-ready" ]; then
  say "building the arm64 bookworm root in $root (once)"
  started=$(date +%s)
  rm -rf "$root" && mkdir -p "$root"
  debootstrap --arch=arm64 --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates bookworm "$root" >/dev/null
  touch "$root/.dqnbot-root-ready"
  say "root built in $(( $(date +%s) - started )) s"
fi

cp /etc/resolv.conf "$root/etc/resolv.conf"
# The host's own trusted certificates (a proxy's CA, where this machine has one) are trusted there too.
if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
  cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/"
  chroot "$root" update-ca-certificates >/dev/null 2>&1 || true
fi
mountpoint -q "$root/proc" || mount -t proc proc "$root/proc"
mountpoint -q "$root/dev" || mount --bind /dev "$root/dev"
sim_pid=
cleanup() {
  [ -n "$sim_pid" ] && kill "$sim_pid" 2>/dev/null || true
  umount "$root/dev" "$root/proc" 2>/dev/null || true
}
trap cleanup EXIT
in_pi() { chroot "$root" /usr/bin/env -i HOME=/root PATH=/usr/local/bin:/usr/bin:/bin PIP_CERT=/etc/ssl/certs/ca-certificates.crt "$@"; }

say "$(in_pi uname -m), $(in_pi python3 --version)"
rm -rf "$root/opt/dqnbot" "$root/opt/venv" && mkdir -p "$root/opt/dqnbot"
git archive HEAD | tar -x -C "$root/opt/dqnbot"
started=$(date +%s)
# docs/hardware.md: python3 -m venv --system-site-packages, then pip install "dqnbot[pi]"; the
# Raspberry Pi archive's python3-picamera2 and python3-lgpio are not in Debian, so the check
# runs gpiozero's mock pins and a fake camera in their place.
in_pi python3 -m venv --system-site-packages /opt/venv
in_pi /opt/venv/bin/pip install --quiet --disable-pip-version-check "/opt/dqnbot[pi]"
say "install: $(( $(date +%s) - started )) s"
say "wheels: $(in_pi /opt/venv/bin/pip list --format=freeze --disable-pip-version-check | tr '\n' ' ')"
if in_pi /opt/venv/bin/python -c "import torch" 2>/dev/null; then say "FAILED: torch came with the pi extra"; exit 1; fi

set +e
mock=$(in_pi /usr/bin/env GPIOZERO_PIN_FACTORY=mock /opt/venv/bin/dqnbot bridge --check 2>&1)
set -e
say "GPIOZERO_PIN_FACTORY=mock dqnbot bridge --check: ${mock//$'\n'/ | }"
echo "$mock" | grep -q -- "--fake-hardware" || { say "FAILED: the mock pin factory's refusal does not point to --fake-hardware"; exit 1; }
say "dqnbot bridge --fake-hardware --check: $(in_pi /opt/venv/bin/dqnbot bridge --fake-hardware --check 2>&1 | tail -n 1)"

bench=$(in_pi /bin/sh -c "cd /opt/dqnbot && /opt/venv/bin/dqnbot bench-runtime --model models/fast.onnx --repeats 200")
say "runtime decision under emulation (not a Pi's speed): $bench"

"$host_bin/dqnbot" sim --realtime --listen "tcp/127.0.0.1:$port" --seed 0 --status-every 0 >/dev/null 2>&1 &
sim_pid=$!
"$host_bin/dqnbot" score --connect "tcp/127.0.0.1:$port" --steps 200 --timeout 120 --json >"${TMPDIR:-/tmp}/pi-check-score.json" &
score_pid=$!
started=$(date +%s.%N)
in_pi /bin/sh -c "cd /opt/dqnbot && /opt/venv/bin/dqnbot run --model models/fast.onnx --connect tcp/127.0.0.1:$port --max-steps 200 --status-every 0"
elapsed=$(echo "$(date +%s.%N) - $started" | bc)
wait "$score_pid"
say "dqnbot run under emulation: 200 decisions in ${elapsed} s, driving the host's dqnbot sim --realtime at 5 Hz"
say "dqnbot score over the wire: $(cat "${TMPDIR:-/tmp}/pi-check-score.json")"

#!/usr/bin/env bash
# Install the uavnav runtime on a companion computer (Raspberry Pi OS / Debian / Ubuntu,
# aarch64 or x86_64) next to a PX4 flight controller. Run as root:
#
#   sudo deploy/install.sh --bundle /path/to/exported-bundle
#
# What it does (each step is idempotent; an edited /etc/uavnav/runtime.toml is kept):
#   1. a system user "uavnav" (no login, no home) in group dialout (serial ports)
#   2. a virtual environment /opt/uavnav/venv with `uavnav[companion]`: numpy, pymavlink,
#      filterpy, onnxruntime, pyserial and their dependencies at the versions pinned (with
#      hashes) in deploy/locks/companion.txt, then uavnav itself; no torch, no gymnasium
#   3. /etc/uavnav/runtime.toml from runtime.example.toml (only if absent), mode 0640
#   4. the exported policy bundle (checked with sha256sum -c and loaded once) to
#      /var/lib/uavnav/policy
#   5. /etc/systemd/system/uavnav-runtime.service and a daemon-reload; the unit is only
#      enabled at boot with --enable, and never started here
#
# Options:
#   --source PATH   the uavnav source tree or wheel to install (default: this repository)
#   --bundle DIR    an exported bundle (`uavnav export BUNDLE --out DIR`) to install
#   --python PY     Python >= 3.11 to build the virtual environment with (default python3)
#   --lock FILE     hash-checked pins to install (default: deploy/locks/companion.txt, made
#                   for every platform and Python >= 3.11 by `make lock`)
#   --no-lock       resolve `uavnav[companion]` afresh instead (newest allowed releases)
#   --root DIR      install below DIR instead of / (for tests and images; implies nothing
#                   about users or systemd, combine with --no-user --no-systemd)
#   --no-user       do not create the service user
#   --no-systemd    do not call systemctl
#   --enable        enable the service at boot (it then flies whenever the computer boots:
#                   only for a vehicle that is meant to do that)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
source_path="$(dirname "$here")"
bundle=""
python="python3"
lock="$here/locks/companion.txt"
root=""
make_user=1
use_systemd=1
enable=0

die() { echo "install.sh: $*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case "$1" in
        --source) source_path="${2:?--source needs a path}"; shift 2 ;;
        --bundle) bundle="${2:?--bundle needs a directory}"; shift 2 ;;
        --python) python="${2:?--python needs an interpreter}"; shift 2 ;;
        --lock) lock="${2:?--lock needs a file}"; shift 2 ;;
        --no-lock) lock=""; shift ;;
        --root) root="${2:?--root needs a directory}"; shift 2 ;;
        --no-user) make_user=0; shift ;;
        --no-systemd) use_systemd=0; shift ;;
        --enable) enable=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

if [ -z "$root" ] && [ "$(id -u)" -ne 0 ]; then
    die "run as root (sudo), or pass --root DIR --no-user --no-systemd for a private install"
fi
if [ -n "$root" ]; then
    mkdir -p "$root"
    root="$(cd "$root" && pwd)"
fi
[ -e "$source_path" ] || die "--source $source_path does not exist"
[ -z "$lock" ] || [ -f "$lock" ] || die "--lock $lock does not exist (or pass --no-lock)"
if [ -d "$source_path" ] && [ ! -f "$source_path/pyproject.toml" ]; then
    die "--source $source_path has no pyproject.toml: pass the uavnav source tree or a wheel"
fi
command -v "$python" >/dev/null || die "$python not found: install Python 3.11 or newer"
"$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || die "$python is $("$python" -V 2>&1); uavnav needs Python >= 3.11 (pass --python)"
"$python" -c 'import ensurepip, venv' 2>/dev/null \
    || die "$python cannot create virtual environments: apt-get install python3-venv"
if [ -n "$bundle" ]; then
    [ -f "$bundle/SHA256SUMS" ] \
        || die "--bundle $bundle has no SHA256SUMS: pass a directory written by uavnav export"
    (cd "$bundle" && sha256sum --check --quiet SHA256SUMS) \
        || die "--bundle $bundle: files do not match SHA256SUMS; copy the directory again"
fi

prefix="$root/opt/uavnav"
venv="$prefix/venv"
etc="$root/etc/uavnav"
state="$root/var/lib/uavnav"
unit_dir="$root/etc/systemd/system"

if [ "$make_user" -eq 1 ]; then
    if ! id uavnav >/dev/null 2>&1; then
        useradd --system --user-group --home-dir /var/lib/uavnav --no-create-home \
            --shell /usr/sbin/nologin --comment "uavnav runtime" uavnav
        echo "install.sh: created system user uavnav"
    fi
    usermod --append --groups dialout uavnav
fi

echo "install.sh: virtual environment $venv"
mkdir -p "$prefix"
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
target="$source_path"
[ -d "$source_path" ] && target="$(cd "$source_path" && pwd)"
pip=("$venv/bin/python" -m pip --disable-pip-version-check)
if [ -n "$lock" ]; then
    echo "install.sh: $(grep -c '^[a-z]' "$lock") pinned packages from $lock (hash-checked)"
    "${pip[@]}" install --progress-bar off --require-hashes -r "$lock"
    echo "install.sh: uavnav from $target (no further dependencies)"
    "${pip[@]}" install --quiet --no-deps --no-build-isolation "$target"
    "${pip[@]}" check || die "the lock $lock does not satisfy $target's dependencies:" \
        "regenerate it (make lock) or pass --no-lock"
else
    echo "install.sh: uavnav[companion] from $target, dependencies resolved afresh (--no-lock)"
    "${pip[@]}" install --progress-bar off "$target[companion]"
fi
if "$venv/bin/python" -c 'import torch' >/dev/null 2>&1; then
    echo "install.sh: warning: torch is importable in $venv; the companion install does not" \
         "need it (uavnav fly would use it for inference)" >&2
fi

install -d -m 0755 "$prefix/docs"
[ -f "$here/../docs/deploy.md" ] && install -m 0644 "$here/../docs/deploy.md" "$prefix/docs/"

install -d -m 0750 "$etc"
if [ ! -f "$etc/runtime.toml" ]; then
    install -m 0640 "$here/runtime.example.toml" "$etc/runtime.toml"
    echo "install.sh: wrote $etc/runtime.toml (edit goals, geofence and connection)"
else
    echo "install.sh: kept existing $etc/runtime.toml"
fi
install -m 0644 "$here/runtime.example.toml" "$etc/runtime.example.toml"
if [ "$make_user" -eq 1 ]; then
    chgrp uavnav "$etc" "$etc/runtime.toml"
fi

if [ -n "$bundle" ]; then
    install -d -m 0755 "$state"
    rm -rf "$state/policy.new"
    mkdir "$state/policy.new"
    cp -p "$bundle"/* "$state/policy.new/"
    "$venv/bin/python" - "$state/policy.new" <<'PY'
import sys

from autonomy.actions import PAPER_ACTIONS
from autonomy.observation import ObservationSpec
from autonomy.policy import Policy, PolicyBundleError, choose_backend

path = sys.argv[1]
try:
    backend, _ = choose_backend("auto", path)
    p = Policy.load(path, expect_observation=ObservationSpec(), expect_actions=PAPER_ACTIONS,
                    backend=backend)
except PolicyBundleError as exc:
    sys.exit(f"install.sh: bundle refused: {exc}")
print(f"install.sh: bundle ok: {p.spec.observation.size()} inputs, "
      f"{p.spec.actions.num_actions} actions, decision period {p.spec.decision_period_s} s, "
      f"inference {p.backend}")
PY
    rm -rf "$state/policy.old"
    [ -d "$state/policy" ] && mv "$state/policy" "$state/policy.old"
    mv "$state/policy.new" "$state/policy"
    rm -rf "$state/policy.old"
    if [ "$make_user" -eq 1 ]; then
        chown -R uavnav:uavnav "$state"
    fi
fi

install -d -m 0755 "$unit_dir"
install -m 0644 "$here/uavnav-runtime.service" "$unit_dir/uavnav-runtime.service"
if [ "$use_systemd" -eq 1 ]; then
    systemctl daemon-reload
    if [ "$enable" -eq 1 ]; then
        systemctl enable uavnav-runtime.service
    fi
fi

cat <<EOF
install.sh: done.
  config:  $etc/runtime.toml
  bundle:  $state/policy
  check:   $venv/bin/uavnav fly --config $etc/runtime.toml --help
  fly:     systemctl start uavnav-runtime     stop: systemctl stop uavnav-runtime
  log:     journalctl -u uavnav-runtime -f    flights: $root/var/log/uavnav/
EOF

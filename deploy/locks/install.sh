#!/usr/bin/env bash
# Install a lock of this folder into a virtual environment, then uavnav from this tree.
#
#   deploy/locks/install.sh LOCK VENV [PYTHON]      (what `make demo` / `make test` run)
#
# 1. VENV is created with PYTHON (default python3) unless it exists.
# 2. Where LOCK pins torch: torch first (alone: its dependencies are pinned in the rest of
#    the lock), the pinned CPU build, hash-checked. Where no index
#    has that build (pip: no matching distribution), the index's build of the same version
#    is installed instead, said loudly and recorded in VENV/torch-fallback.txt; any other
#    failure (a hash mismatch above all) stops the install.
# 3. The rest of LOCK, hash-checked (pip prints each package).
# 4. uavnav from this tree, editable, without dependencies and without build isolation
#    (setuptools and wheel come from the lock); then `pip check`.
set -euo pipefail

lock="${1:?usage: install.sh LOCK VENV [PYTHON]}"
venv="${2:?usage: install.sh LOCK VENV [PYTHON]}"
python="${3:-python3}"
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
[ -f "$lock" ] || { echo "install.sh: no lock $lock (make lock writes it)" >&2; exit 1; }

echo "==> [1/4] virtual environment $venv ($("$python" -V 2>&1))"
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip --disable-pip-version-check)

# The torch entry (pin + hash lines) and everything else, as two requirement files.
awk '/^torch==/{p=1; print; next} p && /^ +--hash/{print; next} {p=0}' "$lock" \
    > "$venv/lock-torch.txt"
awk '/^torch==/{p=1; next} p && /^ +(--hash|#)/{next} {p=0; print}' "$lock" \
    > "$venv/lock-rest.txt"
rm -f "$venv/torch-fallback.txt"
if [ -s "$venv/lock-torch.txt" ]; then
    pin="$(head -1 "$venv/lock-torch.txt" | cut -d' ' -f1)"
    echo "==> [2/4] $pin (the CPU build), hash-checked"
    # --no-deps: torch's own dependencies are pinned in the rest of the lock (step 3).
    if ! "${pip[@]}" install --progress-bar off --require-hashes --no-deps \
            -r "$venv/lock-torch.txt" 2> "$venv/torch-err.txt"; then
        cat "$venv/torch-err.txt" >&2
        if ! grep -q -E "No matching distribution found|ResolutionImpossible" \
                "$venv/torch-err.txt"; then
            echo "install.sh: torch from $lock failed (see above); not falling back" >&2
            exit 1
        fi
        public="${pin%%+*}"
        echo "warning: no index here has ${pin#torch==}; installing $public from the index" \
             "instead (docs/install.md, 'torch: the CPU build')" >&2
        "${pip[@]}" install --progress-bar off "$public"
        echo "$public from the index instead of the CPU build ${pin#torch==}" \
            > "$venv/torch-fallback.txt"
    fi
else
    echo "==> [2/4] no torch in $lock"
fi

echo "==> [3/4] $lock: $(grep -c '^[a-z]' "$venv/lock-rest.txt") pinned packages," \
     "hash-checked (pip prints each)"
"${pip[@]}" install --progress-bar off --require-hashes -r "$venv/lock-rest.txt"

echo "==> [4/4] uavnav from $repo (editable, no further dependencies)"
"${pip[@]}" install --quiet --no-deps --no-build-isolation -e "$repo"
"${pip[@]}" check

#!/usr/bin/env bash
# Mutation testing of the core modules with mutmut (docs/testing.md has the score and the triage).
# Needs the optional extra: .venv/bin/pip install -c constraints.txt -e '.[mutation]' (or mutmut==3.8.1).
# Runs on a snapshot of HEAD in a scratch folder (MUTATION_DIR, default a new temporary one), so the
# working tree is never mutated under anyone's feet. Arguments go to `mutmut run` (e.g. mutant names
# or globs such as 'cogol_ros.offdyn*'). One mutant at a time (MUTATION_CHILDREN, default 1), niced.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
work="${MUTATION_DIR:-$(mktemp -d -t cogol-mutation-XXXXXX)}"
mkdir -p "$work"
git -C "$root" archive HEAD | tar -x -C "$work"
cp "$root/scripts/mutmut.cfg" "$work/setup.cfg"
cd "$work"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$(mktemp -d -t cogol-ros-log-XXXXXX)}"
echo "mutation snapshot of $(git -C "$root" rev-parse --short HEAD) in $work" >&2
start=$(date +%s)
nice -n 15 "$root/.venv/bin/mutmut" run --max-children "${MUTATION_CHILDREN:-1}" "$@" || true
echo "wall time: $(( $(date +%s) - start )) s" >&2
"$root/.venv/bin/mutmut" results --all true > results.txt || true
"$root/.venv/bin/python" "$root/scripts/mutation_summary.py" results.txt

#!/usr/bin/env bash
# What `pip install` gives a user today: a fresh venv, the project built as a wheel and installed WITHOUT
# constraints.txt (the newest releases pyproject.toml allows; torch pinned to the CPU build, as a loose
# requirement pulls a multi-GB CUDA one), then `zoo train` from outside the source tree (the YAML files
# inside the wheel) and the fast tests against that install. The next breaking release of a dependency
# shows up here, not at a user's.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PYTHON=${PYTHON:-python3}
VENV=${NEWEST_VENV:-$ROOT/.venv-newest}
WHEELS=$ROOT/build/newest-wheel
rm -rf "$VENV" "$WHEELS"
"$PYTHON" -m venv "$VENV"
PY=$VENV/bin/python
"$PY" -m pip install --quiet --upgrade pip
"$PY" -m pip install --quiet torch==2.13.0
"$PY" -m pip wheel --quiet --no-deps -w "$WHEELS" .
wheel=$(ls "$WHEELS"/sb3_rmarl-*.whl)
"$PY" -m pip install --quiet "$wheel[dev,extra]"
"$PY" -m pip list --format=freeze 2>/dev/null |
  grep -iE '^(torch|stable.baselines3|gymnasium|pettingzoo|mpe2|supersuit|numpy|pyyaml|sb3.rmarl)==' | tr '\n' ' '
echo
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$work"  # no source tree on sys.path: everything below imports the installed wheel
"$PY" -c "import sb3_rmarl, sys; sys.exit(0 if '$VENV' in sb3_rmarl.__file__ else 'not the wheel: ' + sb3_rmarl.__file__)"
"$PY" -m sb3_rmarl.zoo train --algo maddpg --env simple_spread_v3 -n 300 --eval-freq 0 --seed 0 -f logs
ls logs/maddpg/simple_spread_v3_1/*.zip > /dev/null
"$PY" -m pytest -q -c "$ROOT/pyproject.toml" --rootdir "$ROOT" "$ROOT/tests"

#!/usr/bin/env bash
# waterworld exists only in PettingZoo 1.25 (removed in 1.26; it needs pymunk < 7): a copy of the project venv
# with that PettingZoo, its pymunk and the project's Box2D wheel, then tests/test_waterworld.py in it (and the env
# tests: 1.25 is pyproject.toml's lower bound). The project venv is untouched.
set -euo pipefail
cd "$(dirname "$0")/.."
SOURCE=${VENV:-.venv}
TARGET=${WATERWORLD_VENV:-.venv-waterworld}
rm -rf "$TARGET"
cp -a "$SOURCE" "$TARGET"
PY=$TARGET/bin/python
"$PY" -m pip install --quiet --no-deps "pettingzoo==1.25.0" "pymunk>=6.2,<7"
"$PY" -c "from sb3_rmarl.wrappers import registered_env_ids; import sys; sys.exit(0 if 'sisl/waterworld_v4' in registered_env_ids() else 'sisl/waterworld_v4 is not registered')"
# waterworld, and the env seam on the oldest PettingZoo pyproject.toml allows
"$PY" -m pytest -q -p no:cacheprovider tests/test_waterworld.py tests/test_env.py tests/test_user_env.py

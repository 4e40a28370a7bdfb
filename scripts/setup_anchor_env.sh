#!/usr/bin/env bash
# Create .venv-anchor: the comparison stack (crocoddyl FDDP, mim-solvers CSQP, colmpc) plus csqp,
# in its own virtual environment, because the anchors need pin 4.0.0 while csqp's .venv has 4.1.0.
# The PyPI crocoddyl 3.2.1 wheels are built against pin 4.0.0 and give wrong dynamics with 4.1.0;
# the colmpc 0.4.0 wheel needs pin 4.1.0, so colmpc is built from its sdist against pin 4.0.0.
# Idempotent: does nothing once the stamp matches this script; rerun after editing it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv=.venv-anchor
python="${PYTHON:-python3}"
stamp="$venv/.anchor-installed"
want="$(sha256sum "${BASH_SOURCE[0]}" | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "$venv is up to date" >&2
  exit 0
fi
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip install --quiet)
"${pip[@]}" --upgrade pip
# The verified set (issue 7), plus csqp's own run-time needs in versions that keep pin at 4.0.0.
"${pip[@]}" pin==4.0.0 crocoddyl==3.2.1 mim-solvers==0.3.0 example-robot-data-loaders==5.0.0 \
  cmeel-eigen cmeel-urdfdom-headers jrl-cmakemodules cmeel "cmeel[build]" cmake ninja numdifftools \
  "casadi>=3.6" "osqp>=1.0" numpy scipy matplotlib meshcat pytest
if ! "$venv/bin/python" -c "import pinocchio, colmpc" 2>/dev/null; then
  echo "building colmpc 0.4.0 from its sdist (a few minutes)" >&2
  CMEEL_RUN_TESTS=OFF "${pip[@]}" --no-build-isolation --no-binary colmpc colmpc==0.4.0
fi
"${pip[@]}" --no-deps -e .
"$venv/bin/python" - <<'PY'
import pinocchio as pin
import coal, crocoddyl, mim_solvers, colmpc  # pinocchio first, as the anchors need
assert pin.__version__ == "4.0.0", pin.__version__
print("anchor env:", "pin", pin.__version__, "crocoddyl", crocoddyl.__version__, "coal", coal.__version__)
PY
echo "$want" > "$stamp"

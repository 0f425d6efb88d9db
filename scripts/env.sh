# Source me (bash): the Python that scripts/setup.sh chose on PATH and the agile_nav install tree in
# the environment, as `source install/setup.bash` would do. Safe to source more than once.
_agile_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ "${ROS_DISTRO:-}" != "jazzy" ] && [ -x "$_agile_root/.venv/bin/python" ]; then
  case ":$PATH:" in *":$_agile_root/.venv/bin:"*) ;; *) export PATH="$_agile_root/.venv/bin:$PATH" ;; esac
  export VIRTUAL_ENV="$_agile_root/.venv"
fi
if [ -f "$_agile_root/install/local_setup.bash" ]; then
  _agile_nounset=0; case $- in *u*) _agile_nounset=1; set +u ;; esac
  # shellcheck disable=SC1091
  source "$_agile_root/install/local_setup.bash"
  [ "$_agile_nounset" = 1 ] && set -u
  unset _agile_nounset
fi
# One BLAS thread per process: the graph runs several processes on few cores, and OpenBLAS threads
# spinning against each other made small solves several times slower (measured with the optimizer).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
export AGILE_NAV_ROOT="$_agile_root"
unset _agile_root

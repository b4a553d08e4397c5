#!/usr/bin/env bash
# The one place that sets up what the tests need on a machine, as root (issue 27): `.ci/run` runs
# it first, and the tests run it themselves (once per test process, under a lock,
# `delta_tests::kits`) when something is missing, so `cargo test --workspace` works on a fresh
# machine. Idempotent: a step whose result is there is skipped; the run after the first takes
# well under a second.
#
# What, and why:
#   1. iproute2 (`ip`)          the veth pairs and network namespaces of the EtherCAT tests
#   2. nodejs, npm              the Foxglove viewer kit runs on node
#   3. the Foxglove viewer kit  ../shared/tools/foxglove_view copied to target/foxglove_view and
#                               installed there (Debian's chromium, npm ci): the logs are opened
#                               in the real Foxglove Studio (tests/src/foxglove_kit.rs)
#   4. pysoem 1.1.13            SOEM, the tests' second EtherCAT master (tests/src/soem.rs)
#   5. KickCAT's simulator      ../shared/tools/kickcat_sim built into target/kickcat_sim: CiA 402
#                               drives nobody here wrote (tests/src/kickcat.rs)
#
# Every step says what it installs; a step that fails says which and why, and the script exits 1
# (2: not root). Kits come from $DELTA_FOXGLOVE_VIEW_SRC and $DELTA_KICKCAT_SIM_SRC, else from
# ../shared/tools beside the repository.
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
FOXGLOVE_SRC=${DELTA_FOXGLOVE_VIEW_SRC:-$ROOT/../shared/tools/foxglove_view}
KICKCAT_SRC=${DELTA_KICKCAT_SIM_SRC:-$ROOT/../shared/tools/kickcat_sim}
PYTHON=${DELTA_PYTHON:-python3}
PYSOEM=pysoem==1.1.13

say() { printf 'tests/setup.sh: %s\n' "$*" >&2; }
fail() { say "FAILED: $*"; exit 1; }
apt_install() {
  say "installing with apt-get: $*"
  { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@"; } \
    >"$ROOT/target/test-setup-apt.log" 2>&1 \
    || fail "apt-get install $* (log: target/test-setup-apt.log): $(tail -n 3 "$ROOT/target/test-setup-apt.log")"
}

[ "$(id -u)" = 0 ] || { say "needs root (apt-get, raw sockets, veth pairs): run it as root"; exit 2; }
mkdir -p target

# 1. iproute2
command -v ip >/dev/null || apt_install iproute2
ip -V >/dev/null 2>&1 || fail "ip (iproute2) does not run after its install"

# 2. node and npm
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then apt_install nodejs npm; fi

# 3. the Foxglove viewer kit
fv=target/foxglove_view
if [ -f "$fv/view.mjs" ] && [ -d "$fv/node_modules/@foxglove/studio-base" ] \
  && [ -d "$fv/node_modules/playwright-core" ] && [ -x /usr/bin/chromium ]; then
  :
else
  [ -f "$FOXGLOVE_SRC/view.mjs" ] || fail "the Foxglove viewer kit is not at $FOXGLOVE_SRC (set DELTA_FOXGLOVE_VIEW_SRC)"
  say "installing the Foxglove viewer kit into $fv (Debian's chromium, npm ci: about 200 MB)"
  rm -rf "$fv" && cp -r "$FOXGLOVE_SRC" "$fv" && chmod -R u+w "$fv" || fail "copying $FOXGLOVE_SRC to $fv"
  bash "$fv/install.sh" >target/test-setup-foxglove.log 2>&1 \
    || fail "the viewer kit's install.sh (log: target/test-setup-foxglove.log): $(tail -n 3 target/test-setup-foxglove.log)"
fi

# 4. pysoem
if ! "$PYTHON" -c "import pysoem" 2>/dev/null; then
  "$PYTHON" -m pip --version >/dev/null 2>&1 || apt_install python3-pip
  say "installing $PYSOEM with pip (SOEM, the tests' second EtherCAT master)"
  # Debian's own Python refuses pip installs into it without the flag (PEP 668).
  { "$PYTHON" -m pip install -q "$PYSOEM" || "$PYTHON" -m pip install -q --break-system-packages "$PYSOEM"; } \
    >target/test-setup-pip.log 2>&1 \
    || fail "pip install $PYSOEM (log: target/test-setup-pip.log): $(tail -n 3 target/test-setup-pip.log)"
fi
"$PYTHON" -c "import pysoem" 2>/dev/null || fail "pysoem does not import after its install"

# 5. KickCAT's network simulator
if [ ! -x target/kickcat_sim/network_simulator ]; then
  [ -f "$KICKCAT_SRC/install.sh" ] || fail "the KickCAT kit is not at $KICKCAT_SRC (set DELTA_KICKCAT_SIM_SRC)"
  say "building KickCAT's network_simulator into target/kickcat_sim (apt's cmake, g++, nlohmann-json3-dev, libtinyxml2-dev; about a minute)"
  bash "$KICKCAT_SRC/install.sh" target/kickcat_sim >target/test-setup-kickcat.log 2>&1 \
    || fail "the KickCAT kit's install.sh (log: target/test-setup-kickcat.log): $(tail -n 3 target/test-setup-kickcat.log)"
  [ -x target/kickcat_sim/network_simulator ] || fail "no target/kickcat_sim/network_simulator after its build"
fi

say "ready: ip, the Foxglove viewer kit ($fv), pysoem, KickCAT (target/kickcat_sim)"

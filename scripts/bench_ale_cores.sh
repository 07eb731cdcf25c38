#!/usr/bin/env bash
# Emulator speed of three builds of ALE on this machine, one core, the same ROMs and the same
# random actions (frames per second of `act`, one frame each, no screens read):
#   - `atari-py-0.6`: the ALE 0.6 that the `atari` feature links (atari-env-sys vendors
#     atari-py 0.3.0's; built by cargo, with this machine's C++ compiler);
#   - `source-0.12`: ALE 0.12.1, the C++ of ale-py 0.12.1's PyPI sdist, built here with cmake
#     (Release, its own -O3 and LTO) and the same compiler;
#   - `wheel-0.12`: ale-py 0.12.1's PyPI wheel (built by its maintainers with GCC 14), called
#     from Python — its per-call cost included, so an under-estimate of that build's speed.
# It answers whether moving the `atari` feature to ALE 0.12's source would make isorl's
# emulator faster: the rewards printed show the three emulate the same games.
#
# Usage: bash scripts/bench_ale_cores.sh [frames] [rounds]   (default 40000 frames, 2 rounds)
# Needs: cmake, zlib (zlib1g-dev), a C++17 compiler, `.venv` with ale-py (scripts/test makes
# it), and a `cargo build --release -p isorl --features atari` (for atari-env-sys's library).
# Works in target/ale-cores/. The programs it builds link ALE (GPL-2.0-or-later) and are not
# part of isorl.
set -euo pipefail
cd "$(dirname "$0")/.."
frames="${1:-40000}"
rounds="${2:-2}"
PY="${ISORL_PYTHON:-.venv/bin/python}"
work=target/ale-cores
mkdir -p "$work"

sdist_url=https://files.pythonhosted.org/packages/3e/e8/e69da8a5fb5feafa9fffb32ed8c2b306b7571b77faf779f61e4eb53304ec/ale_py-0.12.1.tar.gz
sdist_sha=c503d574c5983e1063b451201ccb779d935919c0f6bf116fb0f4f8aa4c86d249
if [[ ! -f "$work/ale_py-0.12.1.tar.gz" ]]; then
  curl -sSfL -o "$work/ale_py-0.12.1.tar.gz.part" "$sdist_url"
  mv "$work/ale_py-0.12.1.tar.gz.part" "$work/ale_py-0.12.1.tar.gz"
fi
echo "$sdist_sha  $work/ale_py-0.12.1.tar.gz" | sha256sum -c --quiet
if [[ ! -f "$work/ale_py-0.12.1/build/src/ale/libale.a" ]]; then
  tar -xzf "$work/ale_py-0.12.1.tar.gz" -C "$work"
  echo "building ALE 0.12.1 (log: $work/build.log)"
  { cmake -S "$work/ale_py-0.12.1" -B "$work/ale_py-0.12.1/build" -DCMAKE_BUILD_TYPE=Release \
      -DBUILD_PYTHON_LIB=OFF -DBUILD_CPP_LIB=ON -DSDL_SUPPORT=OFF \
    && cmake --build "$work/ale_py-0.12.1/build" -j "$(nproc)"; } > "$work/build.log" 2>&1 \
    || { tail -20 "$work/build.log" >&2; exit 1; }
fi

old=$(ls -d target/release/build/atari-env-sys-*/out 2>/dev/null | while read -r d; do
  [[ -f "$d/lib/libale_c.a" ]] && echo "$d"; done | head -1)
[[ -n "$old" ]] || { echo "error: no atari-env-sys build; run cargo build --release -p isorl --features atari" >&2; exit 1; }

# One program, compiled against either interface: ALE 0.12 namespaces its classes and its
# logger; ALE 0.6 does neither.
cat > "$work/act.cpp" <<'EOF'
#include <chrono>
#include <cstdio>
#include <cstdlib>
#ifdef ALE_012
#include "ale/ale_interface.hpp"
using ale::ALEInterface;
#else
#include "ale_interface.hpp"
#endif
int main(int argc, char** argv) {
#ifdef ALE_012
  ale::Logger::setMode(ale::Logger::Error);
#endif
  ALEInterface a;
  a.setFloat("repeat_action_probability", 0.0);
  a.setInt("frame_skip", 1);
  a.setInt("random_seed", 1);
  a.loadROM(argv[1]);
  auto actions = a.getMinimalActionSet();
  long frames = atol(argv[2]), reward = 0;
  unsigned s = 1;
  auto t0 = std::chrono::steady_clock::now();
  for (long i = 0; i < frames; i++) {
    s = s * 1103515245u + 12345u;
    reward += a.act(actions[(s >> 16) % actions.size()]);
    if (a.game_over()) a.reset_game();
  }
  double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  printf("%.0f %ld\n", frames / dt, reward);
}
EOF
src="$work/ale_py-0.12.1"
c++ -O2 -std=c++17 -DALE_012 -I "$src/src" -I "$src/build/src/ale" "$work/act.cpp" \
  "$src/build/src/ale/libale.a" -lz -lpthread -flto -o "$work/act-0.12"
inc="$old/include/ale"
c++ -O2 -std=c++17 -w -I "$inc" -I "$inc/common" -I "$inc/emucore" -I "$inc/environment" \
  -I "$inc/games" -I "$inc/controllers" -I "$inc/os_dependent" -I "$inc/external" \
  "$work/act.cpp" "$old/lib/libale_c.a" -lz -lpthread -o "$work/act-0.6"

cat > "$work/act.py" <<'EOF'
import sys, time
from ale_py import ALEInterface, LoggerMode
ALEInterface.setLoggerMode(LoggerMode.Error)
a = ALEInterface()
a.setFloat("repeat_action_probability", 0.0); a.setInt("frame_skip", 1); a.setInt("random_seed", 1)
a.loadROM(sys.argv[1]); actions = a.getMinimalActionSet()
frames, reward, s = int(sys.argv[2]), 0, 1
t0 = time.perf_counter()
for i in range(frames):
    s = (s * 1103515245 + 12345) & 0xFFFFFFFF
    reward += a.act(actions[(s >> 16) % len(actions)])
    if a.game_over():
        a.reset_game()
print(round(frames / (time.perf_counter() - t0)), reward)
EOF
roms=$("$PY" -c "import importlib.util, os; print(os.path.join(os.path.dirname(importlib.util.find_spec('ale_py').origin), 'roms'))")
echo "compiler: $(c++ --version | head -1); $frames frames per run, $rounds interleaved rounds"
echo "| game | round | atari-py-0.6 | source-0.12 | wheel-0.12 (from Python) | rewards (0.6 / 0.12 / wheel) |"
echo "|---|---|---|---|---|---|"
for game in breakout pong space_invaders; do
  for round in $(seq 1 "$rounds"); do
    read -r f06 r06 < <("$work/act-0.6" "$roms/$game.bin" "$frames" 2>/dev/null | tail -1)
    read -r f12 r12 < <("$work/act-0.12" "$roms/$game.bin" "$frames")
    read -r fw rw < <("$PY" "$work/act.py" "$roms/$game.bin" "$frames")
    echo "| $game | $round | $f06 | $f12 | $fw | $r06 / $r12 / $rw |"
  done
done

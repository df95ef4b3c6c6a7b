#!/usr/bin/env bash
# The sweep benchmark and dynid's normal-equation benchmark on one GPU and on the CPU of the
# same machine, side by side: trials per minute (hand-eye sweep: Park + ML refinement, errors,
# zarr writes) and samples per second (TX90 normal equations, float64).
#
#   bash benchmarks/gpu.sh [--quick] [--cpu-only] [--gpu-only]
#
#   --quick     small sizes (a smoke run: compile time dominates, the rates mean little)
#   --cpu-only  skip the GPU half (e.g. to check the script on a machine without one)
#   PY=...      the Python to use (default: python3 if it imports jax, else .venv/bin/python)
#   WHEELS=...  folder of pure-Python wheels for missing dependencies (default benchmarks/wheels)
#
# Runs on the installed jax, whatever its version (the jax < 0.10 pin of pyproject.toml is a CPU
# workaround; nothing here installs jax). The repository is used in place (PYTHONPATH), not
# pip-installed, so its pins do not apply. A missing dependency is installed from $WHEELS into
# .gpu_deps/ (never into the system) only when a wheel for it is there; otherwise the script
# names what is missing and stops.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"

QUICK=0 CPU=1 GPU=1
for a in "$@"; do
    case "$a" in
        --quick) QUICK=1 ;;
        --cpu-only) GPU=0 ;;
        --gpu-only) CPU=0 ;;
        -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
        *) echo "unknown option $a (see --help)" >&2; exit 2 ;;
    esac
done

if [ -z "${PY:-}" ]; then
    if command -v python3 >/dev/null && python3 -c "import jax" 2>/dev/null; then
        PY=python3
    elif [ -x .venv/bin/python ]; then
        PY=.venv/bin/python
    else
        echo "no Python with jax found (set PY=...)" >&2; exit 1
    fi
fi
WHEELS="${WHEELS:-$ROOT/benchmarks/wheels}"
DEPS="$ROOT/.gpu_deps"
export PYTHONPATH="$ROOT:$DEPS${PYTHONPATH:+:$PYTHONPATH}"

# what the two benchmarks import (besides jax)
MODULES=(numpy scipy equinox jaxtyping optimistix jaxopt jaxlie emcee tqdm xarray zarr dask pandas)
missing=()
for m in "${MODULES[@]}"; do
    "$PY" -c "import $m" 2>/dev/null || missing+=("$m")
done
if [ ${#missing[@]} -gt 0 ]; then
    if compgen -G "$WHEELS/*.whl" >/dev/null; then
        echo "installing from $WHEELS into $DEPS: ${missing[*]}"
        pkgs=("${missing[@]}")  # the import names are the distribution names here
        "$PY" -m pip install --quiet --no-index --no-deps --find-links "$WHEELS" \
            --target "$DEPS" "${pkgs[@]}"
    else
        echo "missing Python modules: ${missing[*]} (no wheels in $WHEELS to install them from)" >&2
        exit 1
    fi
fi

"$PY" -c "import jax; print('jax', jax.__version__, 'at', jax.__file__)"

if [ "$QUICK" = 1 ]; then
    SWEEP_ARGS=(--trials 400 --chunk 200 --n-poses 10 --no-peer)
    NE_ARGS=(--n 20000 --chunk 4096 --repeat 2)
else
    SWEEP_ARGS=(--trials 100000 --chunk 2000 --n-poses 20 --no-peer)
    NE_ARGS=(--n 100000 --chunk 4096 --repeat 3)
fi

OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT

run_half() {  # $1: label, $2: JAX_PLATFORMS value
    echo
    echo "=== $1 (JAX_PLATFORMS=$2)"
    JAX_PLATFORMS="$2" "$PY" - "$OUT/$1.json" "${#SWEEP_ARGS[@]}" "${SWEEP_ARGS[@]}" "${NE_ARGS[@]}" <<'EOF'
import json
import sys

out, k = sys.argv[1], int(sys.argv[2])
sweep_args, ne_args = sys.argv[3 : 3 + k], sys.argv[3 + k :]
import jax

dev = jax.devices()[0]
print(f"device: {dev.platform} {dev.device_kind}, {jax.device_count()} device(s)", flush=True)
from benchmarks import normal_equations, sweep

s = sweep.main(sweep_args)
ne = normal_equations.main(ne_args)
res = {
    "device": f"{dev.platform} {dev.device_kind}",
    "trials_per_min": 60.0 * s["trials"] / s["ours_s"],
    "sweep_compile_s": s["compile_s"],
    "samples_per_s": ne["samples_per_s"],
    "ne_first_call_s": ne["first_call_s"],
}
json.dump(res, open(out, "w"))
EOF
}

status=0
if [ "$GPU" = 1 ]; then
    if JAX_PLATFORMS="${GPU_PLATFORM:-cuda}" "$PY" -c "import jax; jax.devices()" 2>/dev/null; then
        run_half gpu "${GPU_PLATFORM:-cuda}" || { echo "GPU half failed (above)" >&2; status=1; }
    else
        echo "no GPU for JAX_PLATFORMS=${GPU_PLATFORM:-cuda}: this jax says" >&2
        JAX_PLATFORMS="${GPU_PLATFORM:-cuda}" "$PY" -c "import jax; jax.devices()" 2>&1 | tail -3 >&2 || true
        status=1
    fi
fi
if [ "$CPU" = 1 ]; then
    run_half cpu cpu || { echo "CPU half failed (above)" >&2; status=1; }
fi

"$PY" - "$OUT" <<'EOF'
import json
import sys
from pathlib import Path

rows = {p.stem: json.loads(p.read_text()) for p in sorted(Path(sys.argv[1]).glob("*.json"))}
if rows:
    print(f"\n{'':28s}" + "".join(f"{k:>22s}" for k in rows))
    print(f"{'device':28s}" + "".join(f"{r['device'][:21]:>22s}" for r in rows.values()))
    for key, label, fmt in (
        ("trials_per_min", "sweep trials / minute", "{:22.3g}"),
        ("sweep_compile_s", "  sweep compile (s)", "{:22.1f}"),
        ("samples_per_s", "normal eq. samples / s", "{:22.3g}"),
        ("ne_first_call_s", "  normal eq. first call (s)", "{:22.1f}"),
    ):
        print(f"{label:28s}" + "".join(fmt.format(r[key]) for r in rows.values()))
    if "gpu" in rows and "cpu" in rows:
        g, c = rows["gpu"], rows["cpu"]
        print(f"GPU / CPU: sweep {g['trials_per_min'] / c['trials_per_min']:.1f}x, "
              f"normal equations {g['samples_per_s'] / c['samples_per_s']:.1f}x")
EOF
exit $status

# Sourced by the project's scripts: installs what is missing and sets the build environment.
# libtorch comes from PyPI's torch==2.13.0 (the version tch 0.26 needs), installed once into a
# cache outside the repository so every clone, and CI, reuse it.
set -euo pipefail

OFFCOMM_CACHE="${OFFCOMM_CACHE:-$HOME/.cache/offcomm}"
TORCH_VERSION=2.13.0
TORCH_DIR="$OFFCOMM_CACHE/torch-$TORCH_VERSION"

say() { printf 'offcomm: %s\n' "$*" >&2; }

ensure_rust() {
    if ! command -v cargo >/dev/null 2>&1; then
        say "cargo not found: install the Rust toolchain (https://rustup.rs) and run this again"
        exit 1
    fi
}

ensure_libtorch() {
    if [ ! -f "$TORCH_DIR/torch/lib/libtorch_cpu.so" ]; then
        local py
        py="$(command -v python3 || true)"
        if [ -z "$py" ]; then
            say "python3 not found: it is needed once, to fetch libtorch from PyPI (torch==$TORCH_VERSION)"
            exit 1
        fi
        say "installing libtorch from PyPI torch==$TORCH_VERSION into $TORCH_DIR (once, about 5 GB)"
        mkdir -p "$OFFCOMM_CACHE"
        rm -rf "$TORCH_DIR.partial"
        "$py" -m pip install --disable-pip-version-check --no-cache-dir --quiet \
            --target "$TORCH_DIR.partial" "torch==$TORCH_VERSION"
        mv "$TORCH_DIR.partial" "$TORCH_DIR"
    fi
    # torch-sys finds libtorch by importing torch; the binaries get an rpath to its lib folder
    # (build.rs), so they start without LD_LIBRARY_PATH.
    export LIBTORCH_USE_PYTORCH=1
    export PYTHONPATH="$TORCH_DIR"
}

# numpy, for the test that loads a dataset export with numpy itself (dataset-server/tests/tools.rs);
# installed beside libtorch, once, and put on PYTHONPATH.
NUMPY_VERSION=2.2.6
NUMPY_DIR="$OFFCOMM_CACHE/numpy-$NUMPY_VERSION"

ensure_numpy() {
    if [ ! -d "$NUMPY_DIR/numpy" ]; then
        say "installing numpy==$NUMPY_VERSION from PyPI into $NUMPY_DIR (once, for the export test)"
        mkdir -p "$OFFCOMM_CACHE"
        rm -rf "$NUMPY_DIR.partial"
        python3 -m pip install --disable-pip-version-check --no-cache-dir --quiet \
            --target "$NUMPY_DIR.partial" "numpy==$NUMPY_VERSION"
        mv "$NUMPY_DIR.partial" "$NUMPY_DIR"
    fi
    export PYTHONPATH="$PYTHONPATH:$NUMPY_DIR"
}

ensure_all() {
    ensure_rust
    ensure_libtorch
    ensure_numpy
}

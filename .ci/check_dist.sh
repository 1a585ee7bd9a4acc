#!/usr/bin/env bash
# The built distributions install and run outside the checkout: `python -m build` makes an sdist and a wheel (from
# the sdist), each goes into a fresh venv (torch==2.13.0 first, pinned), and from an empty folder elsewhere
# `kornia-fn demo` runs the shipped weights and `kornia-fn fit -c NAME` finds the configs shipped in the package.
#   bash .ci/check_dist.sh            (about 2 minutes on the 2-core machine; make check-dist)
# Uses the checkout's .venv for `build` (the dev extra). Leaves nothing behind but what KEEP=1 keeps in $WORK.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PYTHON=${PYTHON:-python3}
BUILD_PYTHON=${BUILD_PYTHON:-$ROOT/.venv/bin/python}
WORK=$(mktemp -d)
[ "${KEEP:-0}" = 1 ] || trap 'rm -rf "$WORK"' EXIT
say() { echo "check_dist: $*" >&2; }

# Build from the tracked files only (a copy), so nothing local (caches, runs/, weights lying around) slips in.
mkdir "$WORK/src"
git ls-files -z | tar --null -cf - -T - | tar -xf - -C "$WORK/src"
say "python -m build in a copy of the tracked files"
(cd "$WORK/src" && "$BUILD_PYTHON" -m build --outdir "$WORK/dist" . >"$WORK/build.log" 2>&1) \
    || { tail -30 "$WORK/build.log"; exit 1; }
ls -l "$WORK/dist" >&2
VERSION=$("$BUILD_PYTHON" -c "import ast, sys; print(next(n.value.value for n in ast.parse(open('kornia_fn/__init__.py').read()).body if isinstance(n, ast.Assign) and n.targets[0].id == '__version__'))")

for dist in "$WORK"/dist/kornia_fn-"$VERSION"-py3-none-any.whl "$WORK"/dist/kornia_fn-"$VERSION".tar.gz; do
    name=$(basename "$dist")
    venv="$WORK/venv-${name%%.tar.gz}"
    say "$name: fresh venv, torch==2.13.0, then the distribution"
    "$PYTHON" -m venv "$venv"
    "$venv/bin/pip" install -q torch==2.13.0
    "$venv/bin/pip" install -q "$dist"
    outside="$WORK/elsewhere"
    mkdir -p "$outside"
    (
        cd "$outside"
        installed=$("$venv/bin/python" -c "import kornia_fn; print(kornia_fn.__version__, kornia_fn.__file__)")
        case "$installed" in "$VERSION $venv"/*) ;; *) say "wrong kornia_fn: $installed"; exit 1 ;; esac
        "$venv/bin/python" -c "import training" 2>/dev/null && { say "a top-level 'training' package is installed"; exit 1; }
        "$venv/bin/kornia-fn" demo --pairs 2 --correspondences 500 >demo.json
        grep -q '"weights": ".*/site-packages/kornia_fn/pretrained/fn_net_any.pt"' demo.json \
            || { cat demo.json; say "demo did not run the shipped weights"; exit 1; }
        config=$("$venv/bin/python" -c "from kornia_fn_training.cli import resolve_config; print(resolve_config('synthetic'))")
        case "$config" in "$venv"/*/site-packages/kornia_fn_training/configs/synthetic.yaml) ;;
            *) say "-c synthetic resolved to $config"; exit 1 ;; esac
        if "$venv/bin/kornia-fn" fit -c synthetc 2>err.txt; then say "an unknown config name was accepted"; exit 1; fi
        grep -q "the shipped configs are finetune, shipped, shipped_any, synthetic, tiny, yfcc" err.txt \
            || { cat err.txt; exit 1; }
        rm -f demo.json err.txt
        [ -z "$(ls -A)" ] || { ls -A; say "the commands left files in the working folder"; exit 1; }
    )
    say "$name: OK (demo on the shipped weights, configs by name, from $outside)"
done
say "OK: $(cd "$WORK/dist" && echo *)"

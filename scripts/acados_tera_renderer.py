#!/usr/bin/env python3
"""Offline drop-in replacement for acados' `t_renderer` (https://github.com/acados/tera_renderer).

acados_template renders its C templates by shelling out (acados_template/utils.py, render_template):

    <TERA_PATH> '<template_glob>' '<template_file>' '<json_path>' '<out_file>'

(run with cwd = the code export directory), and before that checks `<TERA_PATH> --version`
against TERA_DEFAULT_VERSION (0.2.1 at the pinned acados commit). TERA_PATH defaults to
$ACADOS_SOURCE_DIR/bin/t_renderer and can be overridden with the environment variable TERA_PATH.

The original Rust program does:  Tera::new(template_glob) -> render(template_file, Context::from_serialize(json)).
This script does the same through the `pytera` PyPI package (PyO3 bindings of the Rust Tera crate),
so the template semantics are those of Tera itself (pytera 0.1.2 bundles tera 1.20.0; t_renderer 0.2.x uses tera 1.19+).

Usage as a module:  from acados_tera_renderer import render; render(glob, name, json_path, out_path)
Usage as CLI:       acados_tera_renderer.py TEMPLATE_GLOB TEMPLATE_FILE JSON_FILE OUT_FILE
                    acados_tera_renderer.py --version
Exit code 1 and an error message on stdout on failure (like t_renderer).
"""
import json
import sys

# Version reported to acados_template's is_tera_version_sufficient(); must be >= TERA_DEFAULT_VERSION.
T_RENDERER_COMPAT_VERSION = "0.2.1"


def _reject_constant(name):
    # serde_json (used by the original t_renderer) rejects NaN/Infinity; do the same instead of
    # silently producing C code containing "nan"/"inf".
    raise ValueError(f"invalid JSON constant {name!r} (NaN/Infinity are not valid JSON)")


def render(template_glob: str, template_file: str, json_file: str, out_file: str) -> None:
    from pytera import PyTera

    with open(json_file, "r", encoding="utf-8") as f:
        ctx = json.load(f, parse_constant=_reject_constant)
    if not isinstance(ctx, dict):
        raise ValueError("top-level JSON value must be an object")
    tera = PyTera(template_glob)
    # PyTera.render_template(name, **kwargs): kwargs become the Tera context (converted to JSON values).
    out = tera.render_template(template_file, **ctx)
    with open(out_file, "w", encoding="utf-8", newline="") as f:
        f.write(out)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-V", "--version"):
        print(f"t_renderer {T_RENDERER_COMPAT_VERSION}")
        return 0
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if len(argv) != 4:
        print("Usage: t_renderer <TEMPLATE_GLOB> <TEMPLATE_FILE> <JSON_FILE> <OUT_FILE>", file=sys.stderr)
        return 2
    try:
        render(*argv)
    except Exception as e:  # report like t_renderer ("Error: ...", exit 1)
        print(f"Error: {type(e).__name__}: {e}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

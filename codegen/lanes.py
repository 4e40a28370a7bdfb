"""Node functions evaluated at several nodes per call ("lanes"), for the batched sweeps of the runtime.

CasADi's C for an SX Function is straight-line scalar code. The running nodes of a sweep all run the
same instructions on different data, so this module re-emits the Function's SX instructions on
vectors of doubles (the GCC / Clang vector extension): lane l of every vector is node l of the batch,
and one call evaluates 4 nodes with AVX (2 with SSE2 or NEON) for about the price of one: the hot
running-node function falls from ~3.6 to ~1.2 us per node on an AVX2 machine.

The emitted C is width-agnostic: `w5 = w3 * w4` compiles to 2- or 4-wide vector code, chosen by the
preprocessor (__AVX__), and `<fn>_lanes_width()` tells the runtime which. Other compilers, Functions
that are not SX (the coal external is an MX call) and instructions without a vector form get a
one-lane fallback through the scalar CasADi function, so every build works and only the speed
differs. Values agree with the scalar function to rounding (both are the same sequence of IEEE
operations; only fused multiply-adds may be contracted differently).

Straight-line code evaluates everything, but an output entry written as if_else(c, e, 0) (the
Jacobian rows of a far pair, csqp.ocp.OCP._gated) needs e only where c holds: the instructions
that feed nothing else are grouped by condition and run only when some lane of the batch needs
them (`_schedule`), and the entries are exactly those of the scalar function either way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

_OPS = {getattr(ca, name): name[3:] for name in dir(ca) if name.startswith("OP_")}
# operations that map onto vector arithmetic ({a}, {b}: operand vectors)
_ARITHMETIC = {
    "ADD": "{a} + {b}", "SUB": "{a} - {b}", "MUL": "{a} * {b}", "DIV": "{a} / {b}", "NEG": "-{a}",
    "SQ": "{a} * {a}", "TWICE": "2.0 * {a}", "INV": "1.0 / {a}", "ASSIGN": "{a}",
}  # fmt: skip
# comparisons and logic: a lane mask (all ones / zero) turned into 1.0 / 0.0, as CasADi's doubles
_MASKS = {
    "LT": "{a} < {b}", "LE": "{a} <= {b}", "EQ": "{a} == {b}", "NE": "{a} != {b}", "NOT": "{a} == 0.0",
    "AND": "({a} != 0.0) & ({b} != 0.0)", "OR": "({a} != 0.0) | ({b} != 0.0)",
}  # fmt: skip
# libm functions with an exact bitwise / select form: fabs and copysign on the sign bit, fmin and
# fmax as a lane select that keeps C's NaN rule (a NaN operand yields the other one). The
# iterative distance forms run dozens of these per pair: lane-by-lane calls cost them 3x.
_SELECTS = {
    "FABS": "(vd)((vm){a} & ~sign)",
    "COPYSIGN": "(vd)(((vm){a} & ~sign) | ((vm){b} & sign))",
    "FMIN": "lane_select(({a} < {b}) | ({b} != {b}), {a}, {b})",
    "FMAX": "lane_select(({a} > {b}) | ({b} != {b}), {a}, {b})",
}
# other libm calls, lane by lane (exact C semantics); sqrt has a vector instruction (VSQRT below,
# correctly rounded like the scalar one)
_CALLS = {
    "SIN": "sin", "COS": "cos", "TAN": "tan", "ASIN": "asin", "ACOS": "acos", "ATAN": "atan",
    "EXP": "exp", "LOG": "log", "TANH": "tanh", "FLOOR": "floor", "CEIL": "ceil",
    "ATAN2": "atan2", "POW": "pow", "CONSTPOW": "pow", "FMOD": "fmod", "HYPOT": "hypot",
}  # fmt: skip
_LOCALS_PER_LINE = 16


# where the lanes files use the vector form (else they call the scalar function, one node per call)
VECTOR_CONDITION = "defined(__GNUC__) && !defined(CSQP_SCALAR_LANES)"


def lanes_name(function: ca.Function) -> str:
    return f"{function.name()}_lanes"


def _constant(value: float) -> str:
    if np.isnan(value):
        return "NAN"
    if np.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return repr(float(value))


def _statement(function: ca.Function, k: int) -> str | None:
    """The vector C statement of instruction k, or None when it has no vector form."""
    op = _OPS.get(function.instruction_id(k), "?")
    inputs, outputs = function.instruction_input(k), function.instruction_output(k)
    a = f"w{inputs[0]}" if len(inputs) > 0 else ""
    b = f"w{inputs[1]}" if len(inputs) > 1 else ""
    if op == "INPUT":
        return f"w{outputs[0]} = IN({inputs[0]}, {inputs[1]});"
    if op == "OUTPUT":
        return f"OUT({outputs[0]}, {outputs[1]}, w{inputs[0]});"
    if op == "CONST":
        return f"w{outputs[0]} = zero + {_constant(function.instruction_constant(k))};"
    if op in _ARITHMETIC:
        return f"w{outputs[0]} = {_ARITHMETIC[op].format(a=a, b=b)};"
    if op in _MASKS:
        return f"w{outputs[0]} = (vd)(({_MASKS[op].format(a=a, b=b)}) & (vm)one);"
    if op == "IF_ELSE_ZERO":
        return f"w{outputs[0]} = (vd)(({a} != 0.0) & (vm){b});"
    if op == "SQRT":
        return f"w{outputs[0]} = VSQRT({a});"
    if op in _SELECTS:
        return f"w{outputs[0]} = {_SELECTS[op].format(a=a, b=b)};"
    if op in _CALLS:
        args = f"{a}[l], {b}[l]" if b else f"{a}[l]"
        return f"for (l = 0; l < NL; ++l) w{outputs[0]}[l] = {_CALLS[op]}({args});"
    return None


@dataclass(frozen=True)
class _Block:
    """Consecutive instructions run only when one of `guard`'s condition slots is nonzero in some
    lane (an empty guard: always). `zeroed`: the block's slots read after it, set to zero when it
    is skipped (only masked out by an IF_ELSE_ZERO there, but never left uninitialised)."""

    guard: tuple[int, ...]
    instructions: tuple[int, ...]
    zeroed: tuple[int, ...] = ()


def _operands(function: ca.Function, k: int) -> list[int]:
    """The work slots instruction k reads (INPUT and CONST read none)."""
    return [] if _op(function, k) in ("INPUT", "CONST") else list(function.instruction_input(k))


def _op(function: ca.Function, k: int) -> str:
    return _OPS.get(function.instruction_id(k), "?")


def _producers(function: ca.Function) -> dict[int, int]:
    """Work slot -> the instruction that writes it (one writer each: no slot reuse)."""
    return {function.instruction_output(k)[0]: k for k in range(function.n_instructions()) if _op(function, k) != "OUTPUT"}


def _consumers(function: ca.Function, producer: dict[int, int]) -> list[list[tuple[int, int]]]:
    """Per instruction, the (instruction, operand position) pairs that read its slot."""
    n = function.n_instructions()
    consumers: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    for k in range(n):
        for position, slot in enumerate(_operands(function, k)):
            consumers[producer[slot]].append((k, position))
    return consumers


def _gates(function: ca.Function, consumers: list[list[tuple[int, int]]]) -> set[int]:
    """The IF_ELSE_ZERO instructions worth guarding: if_else(c, e, 0) makes e useless where c
    fails. Those feeding output entries only (a far pair's Jacobian rows), and those inside the
    arithmetic whose condition alone would skip at least _MIN_INNER instructions (a far pair's
    exact row value, replaced by its bound: csqp.ocp.OCP._bounded). The small branches of the
    closed forms stay unguarded: their lane tests cost more than they skip (measured: +0.7 %
    instructions per step on the sphere scene's closed loop)."""
    n = function.n_instructions()
    every = {k for k in range(n) if _op(function, k) == "IF_ELSE_ZERO" and consumers[k]}
    outer = {k for k in every if all(_op(function, c) == "OUTPUT" for c, _ in consumers[k])}
    if every == outer:
        return every
    alone: dict[int, int] = {}
    for need in _needs_under(function, consumers, every):
        if need is not None and len(need) == 1:
            (condition,) = need
            alone[condition] = alone.get(condition, 0) + 1
    return outer | {k for k in every - outer if alone.get(function.instruction_input(k)[0], 0) >= _MIN_INNER}


# a gate inside the arithmetic is kept when its condition alone guards this many instructions
_MIN_INNER = 400


def _has_if_else(function: ca.Function) -> bool:
    return function.is_a("SXFunction") and any(_op(function, k) == "IF_ELSE_ZERO" for k in range(function.n_instructions()))


Needs = list[frozenset[int] | None]


def _needs(function: ca.Function) -> Needs | None:
    """Per instruction, the condition slots under which its value can reach an output: None when it
    always can; {c, ...} when it only feeds the value operand of gates IF_ELSE_ZERO(c, .)
    (directly, or through instructions that do), so it is useless unless some c holds. None
    when no instruction is guarded. Needs one work slot per instruction (_unshared_slots)."""
    consumers = _consumers(function, _producers(function))
    needs = _needs_under(function, consumers, _gates(function, consumers))
    return needs if any(need is not None for need in needs) else None


def _needs_under(function: ca.Function, consumers: list[list[tuple[int, int]]], gates: set[int]) -> Needs:
    """_needs for a given set of gates."""
    n = function.n_instructions()
    producer = _producers(function)
    needs: Needs = [None] * n
    for k in reversed(range(n)):
        if _op(function, k) == "OUTPUT":
            continue
        need: set[int] | None = set()
        for consumer, position in consumers[k]:
            if consumer in gates and position == 1 and needs[consumer] is None:
                share: frozenset[int] | None = frozenset([function.instruction_input(consumer)[0]])
            else:  # (a gate's operand is needed only where the gate is: a guarded gate passes its guard on)
                share = needs[consumer]
            if share is None:
                need = None
                break
            need |= share
        needs[k] = _implied_away(function, producer, need) if need else None
    return needs


def _implied_away(function: ca.Function, producer: dict[int, int], need: set[int]) -> frozenset[int]:
    """need without the conditions AND(c, .) whose c is in it: c already covers them (either holds
    in a lane only if c does), and dropping them lets an instruction shared by c's block and a
    block guarded by a condition computed from c's results run before that condition exists."""
    return frozenset(
        s for s in need
        if not (_op(function, producer[s]) == "AND" and any(o in need for o in function.instruction_input(producer[s])))
    )  # fmt: skip


# guarded groups shorter than this are emitted unguarded: the lane test would cost more than it saves
_MIN_GUARDED = 16


def _schedule(function: ca.Function, needs: Needs | None) -> list[_Block]:
    """The instructions in an evaluation order where those under the same guard are contiguous.

    The guarded ones are grouped by guard (larger guards first: an instruction's guard contains
    those of the instructions it feeds); groups shorter than _MIN_GUARDED run unguarded. First
    tried: the always-needed instructions that no guarded one feeds (the conditions among them),
    the groups, then the rest (valid whenever the gates feed outputs only). Otherwise, when a
    condition is computed from guarded values (a far pair's Jacobian guard from its row, whose
    exact value is itself guarded): each pass emits the always-needed instructions whose
    operands are ready, then every group whose guard and operands are. Falls back to the plain
    order, unguarded, when neither is valid. Only valid without work-slot reuse (live_variables
    off): instructions move."""
    n = function.n_instructions()
    plain = [_Block((), tuple(range(n)))]
    if needs is None:
        return plain
    producer = _producers(function)
    guarded = sorted((k for k in range(n) if needs[k] is not None), key=lambda k: (-len(needs[k]), sorted(needs[k]), k))
    groups: list[tuple[frozenset[int], list[int]]] = []
    for k in guarded:
        if groups and groups[-1][0] == needs[k]:
            groups[-1][1].append(k)
        else:
            groups.append((needs[k], [k]))
    small = {k for guard, group in groups if len(group) < _MIN_GUARDED for k in group}
    groups = [(guard, group) for guard, group in groups if len(group) >= _MIN_GUARDED]
    blocks = _conditions_first(function, producer, needs, groups, small)
    if not _valid(function, producer, blocks):
        blocks = _ready_first(function, producer, needs, groups, small)
        if blocks is None or not _valid(function, producer, blocks):
            return plain
    owner = {function.instruction_output(k)[0]: b for b, block in enumerate(blocks) for k in block.instructions}
    read_elsewhere: dict[int, set[int]] = {}
    for b, block in enumerate(blocks):
        for k in block.instructions:
            for slot in _operands(function, k):
                if owner[slot] != b:
                    read_elsewhere.setdefault(owner[slot], set()).add(slot)
    return [_Block(block.guard, block.instructions, tuple(sorted(read_elsewhere.get(b, ())))) if block.guard else block
            for b, block in enumerate(blocks) if block.instructions]  # fmt: skip


_Groups = list[tuple[frozenset[int], list[int]]]


def _conditions_first(function: ca.Function, producer: dict[int, int], needs: Needs, groups: _Groups, small: set[int]) -> list[_Block]:
    """Unguarded instructions that read no guarded value, the groups (small ones unguarded, in
    their place), the unguarded rest."""
    n = function.n_instructions()
    after_guarded = [False] * n
    for k in range(n):
        after_guarded[k] = any(needs[producer[s]] is not None or after_guarded[producer[s]] for s in _operands(function, k))
    blocks = [_Block((), tuple(k for k in range(n) if needs[k] is None and not after_guarded[k]))]
    by_guard = {guard: group for guard, group in groups}
    order = sorted({needs[k] for k in range(n) if needs[k] is not None}, key=lambda g: (-len(g), sorted(g)))
    for guard in order:
        if guard in by_guard:
            blocks.append(_Block(tuple(sorted(guard)), tuple(by_guard[guard])))
        else:
            blocks.append(_Block((), tuple(k for k in sorted(small) if needs[k] == guard)))
    blocks.append(_Block((), tuple(k for k in range(n) if needs[k] is None and after_guarded[k])))
    return blocks


def _ready_first(function: ca.Function, producer: dict[int, int], needs: Needs, groups: _Groups, small: set[int]) -> list[_Block] | None:
    """Passes of: every unguarded instruction whose operands are computed (program order), then
    for every group whose guard slots are, its instructions whose operands are (a group's next
    block may wait for a condition computed in its first: nested conditions), those fewer than
    _MIN_GUARDED unguarded. None when a pass adds nothing."""
    pending = [k for k in range(function.n_instructions()) if needs[k] is None or k in small]
    waiting = [(guard, list(group)) for guard, group in groups]
    done: set[int] = set()
    blocks: list[_Block] = []

    def take(instructions: list[int]) -> tuple[list[int], list[int]]:
        ready, rest = [], []
        for k in instructions:
            if all(producer[s] in done for s in _operands(function, k)):
                ready.append(k)
                done.add(k)
            else:
                rest.append(k)
        return ready, rest

    while pending or waiting:
        ready, pending = take(pending)
        if ready:
            blocks.append(_Block((), tuple(ready)))
        progress = bool(ready)
        for i, (guard, group) in enumerate(waiting):
            if not all(producer[c] in done for c in guard):
                continue
            ready, rest = take(group)
            waiting[i] = (guard, rest)
            if ready:
                blocks.append(_Block(tuple(sorted(guard)) if len(ready) >= _MIN_GUARDED else (), tuple(ready)))
                progress = True
        waiting = [(guard, group) for guard, group in waiting if group]
        if not progress:
            return None
    return blocks


def _valid(function: ca.Function, producer: dict[int, int], blocks: list[_Block]) -> bool:
    """Whether every guard and operand is computed before it is read."""
    done: set[int] = set()
    for block in blocks:
        if any(producer[c] not in done for c in block.guard):
            return False
        for k in block.instructions:
            if any(producer[s] not in done for s in _operands(function, k)):
                return False
            done.add(k)
    return True


def _vector_body(function: ca.Function, needs: Needs | None = None) -> list[str] | None:
    """Statements of the vector branch, or None when the Function cannot have one. needs: its
    guards (_unshared_slots), None for plain straight-line code."""
    if not function.is_a("SXFunction"):
        return None
    statements = [_statement(function, k) for k in range(function.n_instructions())]
    if any(s is None for s in statements):
        return None
    slots = sorted({function.instruction_output(k)[0] for k in range(function.n_instructions())
                    if _OPS.get(function.instruction_id(k)) != "OUTPUT"})  # fmt: skip
    names = [f"w{i}" for i in slots]
    declarations = [
        "    vd " + ", ".join(names[i : i + _LOCALS_PER_LINE]) + ";" for i in range(0, len(names), _LOCALS_PER_LINE)
    ]
    body = []
    for block in _schedule(function, needs):
        if not block.guard:
            body += ["    " + statements[k] for k in block.instructions]
            continue
        body.append("    if (" + " || ".join(f"lane_any(w{c})" for c in block.guard) + ") {")
        body += ["        " + statements[k] for k in block.instructions]
        if block.zeroed:
            body += ["    } else {"] + ["        " + f"w{s} = zero;" for s in block.zeroed]
        body.append("    }")
    return declarations + ["    int l = 0;", "    (void)l;"] + body


def _unshared_slots(function: ca.Function) -> tuple[ca.Function, Needs | None]:
    """(the same SX Function with one work slot per instruction, its guards), so that _schedule
    may reorder its instructions (CasADi otherwise reuses a slot once its value is dead); (the
    Function itself, None) when nothing would be guarded, so that its lanes stay as they were."""
    if not _has_if_else(function):
        return function, None
    inputs = function.sx_in()
    unshared = ca.Function(function.name(), inputs, function.call(inputs), function.name_in(), function.name_out(),
                           {"cse": True, "live_variables": False})  # fmt: skip
    needs = _needs(unshared)
    return (unshared, needs) if needs is not None else (function, None)


def _lane_macros(n_in: int, n_out: int) -> str:
    def gather(width: int) -> str:
        return "#define IN(i, k) ((vd){" + ", ".join(f"arg[{lane * n_in} + (i)][k]" for lane in range(width)) + "})"

    def scatter(width: int) -> str:
        stores = ", ".join(f"res[{lane * n_out} + (o)][k] = (v)[{lane}]" for lane in range(width))
        return f"#define OUT(o, k, v) ({stores})"

    return "\n".join(["#if NL == 4", gather(4), scatter(4), "#elif NL == 2", gather(2), scatter(2), "#else",
                      gather(1), scatter(1), "#endif"])  # fmt: skip


def lanes_source(function: ca.Function, one_lane: bool = False) -> tuple[str, str]:
    """(header, source) of `<fn>_lanes` and `<fn>_lanes_width` for a generated function `<fn>`.
    one_lane: one node per call on every machine (the terminal node: the lanes' selects and
    vector square roots instead of libm calls, not the vector width, are what it is for)."""
    return _lanes_source(function, _vector_body(*_unshared_slots(function)), one_lane)


def _lanes_source(function: ca.Function, body: list[str] | None, one_lane: bool = False) -> tuple[str, str]:
    fn, name = function.name(), lanes_name(function)
    n_in, n_out = function.n_in(), function.n_out()
    width_note = "1 (the lane form for its guarded blocks)" if one_lane else "4 with AVX, 2 with other vector units, 1 without the vector extension"
    header = f"""/* {name}: {fn} in csqp's lane form ({"one node per call" if one_lane else "several nodes per call, SIMD lanes"}).
 * Generated by csqp; do not edit. */
#ifndef {name.upper()}_H
#define {name.upper()}_H

/* Nodes per call: {width_note}. */
int {name}_width(void);
/* Evaluates {fn} for {name}_width() nodes: arg[l * {n_in} + i] is
 * input i of lane l and res[l * {n_out} + o] its output o (every pointer non-NULL, outputs dense).
 * Returns 0, or nonzero when an evaluation failed. */
int {name}(const double *const *arg, double *const *res);

#endif
"""
    fallback = f"""int {name}_width(void) {{ return 1; }}

int {name}(const double *const *arg, double *const *res)
{{
    const double *a[{max(function.sz_arg(), 1)}];
    double *r[{max(function.sz_res(), 1)}], w[{function.sz_w() + 1}];
    int iw[{function.sz_iw() + 1}], i;
    for (i = 0; i < {n_in}; ++i)
        a[i] = arg[i];
    for (i = 0; i < {n_out}; ++i)
        r[i] = res[i];
    return {fn}(a, r, iw, w, 0);
}}"""
    intro = f"""/* {fn} at several nodes per call: each of its SX instructions applied to a
 * vector of doubles, one node per lane (GCC / Clang vector extension; see csqp's codegen/lanes.py).
 * Generated by csqp; do not edit. */
#include "{name}.h"

#include <math.h>

#include "{fn}.h"
"""
    if body is None:
        return header, f"{intro}\n/* no vector form (not an SX function, or an instruction without one): one node per call */\n{fallback}\n"
    vector = "\n".join(
        [
            f"#if {VECTOR_CONDITION}",
            *(["#define NL 1"] if one_lane else ["#if defined(__AVX__)", "#define NL 4", "#else", "#define NL 2", "#endif"]),
            "typedef double vd __attribute__((vector_size(8 * NL)));",
            "#if NL == 4",
            "#include <immintrin.h>",
            "#define VSQRT(x) ((vd)_mm256_sqrt_pd((__m256d)(x)))",
            "#elif NL == 2 && defined(__SSE2__)",
            "#include <emmintrin.h>",
            "#define VSQRT(x) ((vd)_mm_sqrt_pd((__m128d)(x)))",
            "#elif NL == 2 && defined(__ARM_NEON) && defined(__aarch64__)",
            "#include <arm_neon.h>",
            "#define VSQRT(x) ((vd)vsqrtq_f64((float64x2_t)(x)))",
            "#else",
            "static inline vd csqp_vsqrt(vd x) { int l; for (l = 0; l < NL; ++l) x[l] = sqrt(x[l]); return x; }",
            "#define VSQRT(x) csqp_vsqrt(x)",
            "#endif",
            "typedef long long vm __attribute__((vector_size(8 * NL)));",
            "static inline vd lane_select(vm mask, vd a, vd b) { return (vd)(((vm)a & mask) | ((vm)b & ~mask)); }",
            *(["static inline int lane_any(vd condition) { int l; for (l = 0; l < NL; ++l) if (condition[l] != 0.0) return 1; return 0; }"]
              if any("lane_any(" in line for line in body) else []),
            _lane_macros(n_in, n_out),
            "",
            f"int {name}_width(void) {{ return NL; }}",
            "",
            f"int {name}(const double *const *arg, double *const *res)",
            "{",
            "    const vd zero = {0}, one = zero + 1.0;",
            "    const vm sign = (vm)(-zero);  /* -0.0: only the sign bit set, in every lane */",
            *body,
            "    (void)one;",
            "    (void)sign;",
            "    return 0;",
            "}",
            "",
            "#else /* no vector extension: one node per call through the scalar function */",
            "",
            fallback,
            "#endif",
        ]
    )
    return header, f"{intro}\n{vector}\n"


def write_lanes(function: ca.Function, directory: Path, one_lane: bool = False) -> list[str]:
    """Write `<fn>_lanes.h` / `.c` next to the scalar function `<fn>.c`; returns the file names.

    Where the lanes file has a vector form, nothing calls the scalar function but its one-lane
    fallback, so `<fn>.c` is wrapped to compile only under the fallback's condition: its -O2
    compile is most of a large solver's build (52 of 147 s with 24 swept pairs) and bought nothing.
    """
    body = _vector_body(*_unshared_slots(function))
    header, source = _lanes_source(function, body, one_lane)
    name = lanes_name(function)
    (directory / f"{name}.h").write_text(header)
    (directory / f"{name}.c").write_text(source)
    if body is not None:
        scalar = directory / f"{function.name()}.c"
        scalar.write_text(f"/* Compiled only where {name}.c falls back to it (csqp codegen/lanes.py). */\n"
                          f"#if !({VECTOR_CONDITION})\n{scalar.read_text()}#endif\n")  # fmt: skip
    return [f"{name}.c", f"{name}.h"]

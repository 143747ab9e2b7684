"""Shared pieces of the fuzz suite: profiles, file-content mutators and the outcome rule.

Outcome rule: every generated case ends either in a typed error (:class:`SinrefError`) or in a
result that passes the reader's own validity check (finite, in range, the right shape). Anything
else — another exception, a hang (a case over :data:`CASE_TIMEOUT_S`), a NaN that got through — fails
the test, and hypothesis shrinks it to the smallest input that shows it.

Profiles (``SINREF_FUZZ``): ``fast`` (default; :data:`FAST_EXAMPLES` cases per reader, part of the
default test run) and ``long`` (:data:`LONG_EXAMPLES` per reader, on demand:
``SINREF_FUZZ=long .venv/bin/pytest tests/fuzz -p no:cacheprovider``). ``SINREF_FUZZ_REPORT=path``
writes the cases tried per reader (and how many were typed errors / accepted) as JSON.
"""

from __future__ import annotations

import atexit
import copy
import json
import math
import os
import signal
from collections import Counter, defaultdict
from contextlib import contextmanager

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from sinref_app.errors import SinrefError

FAST_EXAMPLES = int(os.environ.get("SINREF_FUZZ_FAST_EXAMPLES", "30"))
LONG_EXAMPLES = int(os.environ.get("SINREF_FUZZ_LONG_EXAMPLES", "1000"))
CASE_TIMEOUT_S = 30  # a reader that takes longer on a tiny file is hanging

_common = dict(deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much,
                                      HealthCheck.function_scoped_fixture])
# the fast profile is derandomised (the same cases every run: a default test run that passes passes
# again); the long profile explores new cases each run
settings.register_profile("sinref-fuzz-fast", max_examples=FAST_EXAMPLES, derandomize=True, **_common)
settings.register_profile("sinref-fuzz-long", max_examples=LONG_EXAMPLES, derandomize=False, **_common)
PROFILE = "sinref-fuzz-long" if os.environ.get("SINREF_FUZZ", "fast") == "long" else "sinref-fuzz-fast"
FUZZ = settings.get_profile(PROFILE)

# ------------------------------------------------------------------ the outcome rule and counts

TALLY: dict[str, Counter] = defaultdict(Counter)


def _write_report() -> None:
    path = os.environ.get("SINREF_FUZZ_REPORT")
    if path and TALLY:
        with open(path, "w") as f:
            json.dump({"profile": PROFILE, "readers": {k: dict(v) for k, v in sorted(TALLY.items())}}, f, indent=1)


atexit.register(_write_report)


@contextmanager
def time_limit(seconds: int = CASE_TIMEOUT_S):
    def fire(signum, frame):
        raise TimeoutError(f"case ran over {seconds} s (a hang)")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def outcome(reader: str, fn, validate=lambda r: None) -> str:
    """Run one case: "typed" (a SinrefError) or "ok" (the result passed ``validate``); anything
    else propagates and fails the case."""
    TALLY[reader]["cases"] += 1
    try:
        with time_limit():
            result = fn()
    except SinrefError as e:
        assert str(e).strip(), f"{reader}: a typed error without a message"
        TALLY[reader]["typed_error"] += 1
        return "typed"
    validate(result)
    TALLY[reader]["accepted"] += 1
    return "ok"


def finite(a, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    assert np.all(np.isfinite(arr)), f"silent non-finite value in {what}: {arr}"
    return arr


def rigid(T, what: str) -> None:
    T = finite(T, what)
    assert T.shape == (4, 4), f"{what} has shape {T.shape}"
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0, f"{what} is not a rotation"
    assert np.allclose(T[3], [0, 0, 0, 1]), f"{what} bottom row {T[3]}"


# ------------------------------------------------------------------ generators

JUNK = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 0.0, -1.0]),
    st.text(max_size=6), st.just([]), st.just({}), st.lists(st.floats(allow_nan=True), max_size=5),
    st.just("\udcff\udcfe"),  # a lone surrogate: what a non-UTF-8 byte becomes in a str
)


def _paths(obj, prefix=()):
    """Every (container, key) pair in a JSON tree."""
    if isinstance(obj, dict):
        for k in list(obj):
            yield obj, k
            yield from _paths(obj[k])
    elif isinstance(obj, list):
        for i in range(len(obj)):
            yield obj, i
            yield from _paths(obj[i])


@st.composite
def mutated_tree(draw, valid, max_ops: int = 3):
    """A deep copy of the JSON tree ``valid`` with 1-3 edits: a value replaced by junk (NaN, inf,
    huge, wrong type), deleted, wrapped in a list, or a key added."""
    obj = copy.deepcopy(valid)
    for _ in range(draw(st.integers(1, max_ops))):
        spots = list(_paths(obj))
        if not spots:
            return draw(JUNK)
        box, key = draw(st.sampled_from(spots))
        op = draw(st.sampled_from(["junk", "junk", "delete", "wrap", "add", "scale"]))
        if op == "junk":
            box[key] = draw(JUNK)
        elif op == "delete":
            if isinstance(box, dict):
                del box[key]
            else:
                box.pop(key)
        elif op == "wrap":
            box[key] = [box[key]]
        elif op == "add" and isinstance(box, dict):
            box[draw(st.text(max_size=5))] = draw(JUNK)
        elif op == "scale" and isinstance(box[key], (int, float)) and not isinstance(box[key], bool):
            box[key] = box[key] * draw(st.sampled_from([-1, 0, 1e-9, 1e9, 1e300]))
    return obj


def dumps(obj) -> bytes:
    return json.dumps(obj, allow_nan=True, default=str).encode("utf-8", "surrogatepass")


@st.composite
def mutated_bytes(draw, data: bytes):
    """Raw damage to a file's bytes: truncated, emptied, bytes flipped / inserted, non-UTF-8, random."""
    kind = draw(st.sampled_from(["truncate", "empty", "flip", "insert", "non_utf8", "random", "duplicate"]))
    if kind == "truncate":
        return data[: draw(st.integers(0, max(len(data) - 1, 0)))]
    if kind == "empty":
        return b""
    if kind == "flip" and data:
        b = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] = draw(st.integers(0, 255))
        return bytes(b)
    if kind == "insert":
        i = draw(st.integers(0, len(data)))
        return data[:i] + draw(st.binary(min_size=1, max_size=16)) + data[i:]
    if kind == "non_utf8":
        i = draw(st.integers(0, len(data)))
        return data[:i] + b"\xff\xfe\xc3" + data[i:]
    if kind == "duplicate":
        return data + data
    return draw(st.binary(max_size=256))


def file_contents(valid_obj) -> st.SearchStrategy[bytes]:
    """Content for a JSON file: structural edits of the valid tree (mostly), raw byte damage, or
    the valid file itself (a reader must accept it)."""
    text = dumps(valid_obj)
    return st.one_of(mutated_tree(valid_obj).map(dumps), mutated_tree(valid_obj).map(dumps),
                     mutated_bytes(text), st.just(text))


def text_contents(valid_text: str) -> st.SearchStrategy[bytes]:
    """Content for a text (YAML / CSV) file: line-level edits, junk tokens, raw byte damage."""
    data = valid_text.encode()

    @st.composite
    def lines(draw):
        ls = valid_text.splitlines()
        for _ in range(draw(st.integers(1, 3))):
            if not ls:
                break
            i = draw(st.integers(0, len(ls) - 1))
            op = draw(st.sampled_from(["junk", "drop", "dup", "nan"]))
            if op == "junk":
                parts = ls[i].split(draw(st.sampled_from([",", ":", " "])))
                j = draw(st.integers(0, len(parts) - 1))
                parts[j] = draw(st.sampled_from(["nan", "inf", "-inf", "1e999", "-1", "", "abc", "1e308", "0", "\udcff"]))
                ls[i] = draw(st.sampled_from([",", ":", " "])).join(parts)
            elif op == "drop":
                ls.pop(i)
            elif op == "dup":
                ls.insert(i, ls[i])
            else:
                ls[i] = ls[i].replace("1", "nan", 1)
        return "\n".join(ls).encode("utf-8", "surrogateescape")

    return st.one_of(lines(), lines(), mutated_bytes(data), st.just(data))


def is_finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

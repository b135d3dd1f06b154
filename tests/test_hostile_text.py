"""Hostile text inputs through the real CLI: every one gets exactly one line on stderr and exit
status 1 (bad input) or 2 (usage), in bounded time and memory, with no traceback, no warning
text and no file created.

Each input is built in the test (nothing big is committed). The table runs in subprocesses
under an address-space limit (a hang is caught by the timeout, a memory blow-up by the limit);
the processes of the table start together, a few at a time, so the table costs seconds.
"""

from __future__ import annotations

import csv
import io
import os
import resource
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

MEMORY = 2 << 30  # address space of one run; a normal run needs a fraction of it
TIMEOUT = 60  # seconds: a hang detector only (every case takes well under a second or two)

SPEC = "pose: {left_elbow: [0, 0.3, 0]}\n"
TIMELINE = "keyframes: [{time: 0}, {time: 0.1, pose: {head: [0, 0.2, 0]}}]\n"


def _bounded(close_stdout: bool = False):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))
        if close_stdout:
            os.close(1)

    return apply


def posecli(args, cwd, *, stdin=b"", env=None, close_stdout=False):
    full_env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "OPENBLAS_NUM_THREADS":
                "1", **(env or {})}
    return subprocess.run([sys.executable, "-m", "posecli", *args], cwd=cwd, input=stdin,
                          stdout=None if close_stdout else subprocess.PIPE,
                          stderr=subprocess.PIPE, env=full_env, timeout=TIMEOUT,
                          preexec_fn=_bounded(close_stdout))


def nest(depth: int, inner: str = "0") -> str:
    return "[" * depth + inner + "]" * depth


def alias_bomb(levels: int = 9) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for k in range(1, levels):
        lines.append(f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 10) + "]")
    return "\n".join(lines) + "\n"


def spec_case(text, *extra, output="out.obj", command="pose"):
    """A case that writes ``text`` as s.yaml and poses it."""
    def build(d: Path):
        (d / "s.yaml").write_text(text) if isinstance(text, str) else (d / "s.yaml").write_bytes(
            text)
        if command == "batch":
            return ["batch", "tiny", "s.yaml", "-o", output, *extra], b"", {}
        return ["pose", "tiny", "s.yaml", "-o", output, *extra], b"", {}
    return build


def args_case(*args, stdin=b"", files=None, env=None):
    def build(d: Path):
        for name, content in (files or {}).items():
            (d / name).write_text(content)
        return list(args), stdin, env or {}
    return build


def stream_case(text: str):
    return args_case("batch", "tiny", "-", "-o", "{index}.obj", stdin=text.encode())


def big_comment(d: Path):
    with open(d / "s.yaml", "wb") as handle:
        handle.write(b"# ")
        chunk = b"x" * (1 << 20)
        for _ in range(100):
            handle.write(chunk)
        handle.write(b"\n" + SPEC.encode())
    return ["pose", "tiny", "s.yaml", "-o", "out.obj"], b"", {}


def big_list(d: Path):
    (d / "s.yaml").write_text("betas: [" + "0, " * 7_000_000 + "0]\n")  # about 20 MB
    return ["pose", "tiny", "s.yaml", "-o", "out.obj"], b"", {}


HUGE = {"400": "9" * 400, "5000": "9" * 5000}

BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 10 0
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 90 0 0 0 0
0 91 0 0 0 0
"""


def bvh_case(old: str, new: str, encoding: str = "utf-8"):
    """``posecli info`` of the BVH above with ``old`` replaced by ``new``."""
    assert old in BVH

    def build(d: Path):
        (d / "m.bvh").write_bytes(BVH.replace(old, new, 1).encode(encoding))
        return ["info", "m.bvh"], b"", {}
    return build


# (id, build, exit status, text the one error line must hold)
CASES = [
    # deep nesting
    ("yaml nesting 500", spec_case(f"pose:\n  head: {nest(500)}\n"), 1, "nesting deeper"),
    ("yaml nesting 5000", spec_case(f"pose:\n  head: {nest(5000)}\n"), 1, "line 2, column"),
    ("yaml block nesting", spec_case("".join(f"{'  ' * k}k{k}:\n" for k in range(300))), 1,
     "nesting deeper"),
    ("json document nesting", spec_case('{"pose": {"head": ' + nest(800) + "}}"), 1,
     "nesting deeper"),
    ("json lines nesting", stream_case('{"pose": ' + nest(100_000) + "}\n"), 1,
     "<stdin>: line 1: nesting deeper"),
    ("json lines nesting 200", stream_case('{"pose": ' + nest(200) + "}\n"), 1,
     "nesting deeper"),
    # huge integers
    *[(f"spec transl {n} digits", spec_case(f"transl: [0, {v}, 0]\n"), 1,
       f"transl[1]: expected a number, found an integer of {int(n):,} digits")
      for n, v in HUGE.items()],
    *[(f"betas {n} digits", spec_case(f"betas: [{v}]\n"), 1, "betas[0]: expected a number")
      for n, v in HUGE.items()],
    *[(f"keyframe time {n} digits",
       spec_case(f"keyframes: [{{time: 0}}, {{time: {v}}}]\n", output="o.glb"), 1,
       "keyframes[1].time: expected a number") for n, v in HUGE.items()],
    *[(f"ik tolerance {n} digits",
       spec_case(f"ik: {{targets: {{left_wrist: [0.3, 1, 0]}}, tolerance: {v}}}\n"), 1,
       "ik.tolerance: expected a number") for n, v in HUGE.items()],
    *[(f"ik max_iterations {n} digits",
       spec_case(f"ik: {{targets: {{left_wrist: [0.3, 1, 0]}}, max_iterations: {v}}}\n"), 1,
       "ik.max_iterations: expected") for n, v in HUGE.items()],
    *[(f"json lines {n} digits", stream_case('{"betas": [' + v + "]}\n"), 1,
       "<stdin>: line 1: expected a number") for n, v in HUGE.items()],
    ("hex integer 5000 digits", spec_case("transl: [0x" + "f" * 5000 + ", 0, 0]\n"), 1,
     "transl[0]: expected a number"),
    ("sexagesimal integer", spec_case("transl: [1" + ":59" * 30 + ", 0, 0]\n"), 1,
     "transl[0]: expected a number"),
    ("float overflow 1e400", spec_case("transl: [1.0e+400, 0, 0]\n"), 1,
     "transl[0]: expected a finite number"),
    ("betas 1e300", spec_case("betas: [1.0e+300]\n"), 1,
     "betas[0]: expected a number of magnitude at most 1e+09, found 1e+300"),
    ("transl 1e300", spec_case("transl: [0, -1.0e+300, 0]\n"), 1, "transl[1]: expected a"),
    ("ik vertex huge", spec_case("ik: {targets: {t: {position: [0, 1, 0], vertex: 1"
                                 + "0" * 40 + "}}}\n"), 1, "ik.targets.t.vertex: expected a"),
    # declared sizes
    ("/dev/zero as spec", args_case("pose", "tiny", "/dev/zero", "-o", "out.obj"), 1,
     "/dev/zero: more than 67,108,864 bytes"),
    ("/dev/zero as list", args_case("batch", "tiny", "--from-list", "/dev/zero", "-o",
                                    "{stem}.obj"), 1, "/dev/zero: more than"),
    ("100 MB comment", big_comment, 1, "s.yaml: more than 67,108,864 bytes"),
    ("20 MB list", big_list, 1, "more than 1,000,000 nodes"),
    ("alias bomb top level", spec_case(alias_bomb()), 1, "more than 1,000,000 nodes"),
    ("alias bomb under pose", spec_case("pose:\n  head: &h [0, 0, 0]\n" + "".join(
        f"  {n}: *h\n" for n in ("neck",)) + "extra:\n" + "".join(
        "  " + line + "\n" for line in alias_bomb().splitlines())), 1, "more than 1,000,000"),
    ("alias bomb in a stream", stream_case("---\n" + alias_bomb()), 1, "more than 1,000,000"),
    ("alias bomb depth", spec_case("a0: &a0 [0]\n" + "".join(
        f"a{k}: &a{k} [*a{k - 1}]\n" for k in range(1, 150))), 1, "nesting deeper"),
    ("fps 1e9", spec_case("fps: 1.0e+9\n" + TIMELINE, output="o.glb"), 1,
     "fps: expected frames per second in"),
    ("time 1e12", spec_case("keyframes: [{time: 0}, {time: 1.0e+12}]\n", output="o.glb"), 1,
     "keyframes[1].time: expected a number of magnitude at most 1e+09"),
    ("time 1e9", spec_case("keyframes: [{time: 0}, {time: 1.0e+9}]\n", output="o.glb"), 1,
     "30,000,000,001 exceeds the limit of 10,000,000 frames"),
    ("fps times time", spec_case("fps: 1.0e+6\nkeyframes: [{time: 0}, {time: 100000}]\n",
                                 output="o.glb"), 1, "exceeds the limit of 10,000,000 frames"),
    ("--fps 5e5 long", spec_case("keyframes: [{time: 0}, {time: 1000}]\n", "--fps", "5e5",
                                 output="o.glb"), 1, "exceeds the limit"),
    ("frames times joints", spec_case("fps: 1.0e+6\nkeyframes: [{time: 0}, {time: 9}]\n",
                                      output="o.glb"), 1, "9,000,001 frames of 24 joints: the "
     "run needs"),
    ("ik targets many", spec_case("ik:\n  targets:\n" + "".join(
        f"    t{k}: {{joint: head, position: [0, 1, 0]}}\n" for k in range(10_001))), 1,
     "ik.targets: 10,001 exceeds the limit of 10,000 targets"),
    ("list entries many", args_case("batch", "tiny", "--from-list", "l.txt", "-o", "{stem}.obj",
                                    "--keep-going", env={"POSECLI_MAX_INPUTS": "1000"},
                                    files={"l.txt": "x.yaml\n" * 2000}), 1,
     "l.txt: line 1001: 1,001 exceeds the limit of 1,000 inputs"),
    ("stream documents many", args_case("batch", "tiny", "-", "-o", "{index}.obj",
                                        env={"POSECLI_MAX_INPUTS": "1000"},
                                        stdin=b"{}\n" * 2000), 1, "1,001 exceeds the limit"),
    # wrong types
    ("numeric string", spec_case('betas: ["1.0"]\n'), 1, "quoted number is text"),
    ("exponent without sign", spec_case("transl: [1e3, 0, 0]\n"), 1, "1.0e+12"),
    ("complex-looking", spec_case("transl: [1+2j, 0, 0]\n"), 1, "expected a number, found the "
                                                                "string '1+2j'"),
    ("boolean for a number", spec_case("transl: [true, 0, 0]\n"), 1,
     "transl[0]: expected a number, found the boolean True"),
    ("boolean weight", spec_case("ik: {targets: {left_wrist: {position: [0, 1, 0], weight: "
                                 "yes}}}\n"), 1, "weight: expected a number, found the boolean"),
    ("string fps", spec_case('fps: "30"\n' + TIMELINE, output="o.glb"), 1, "fps: expected a"),
    *[(f"fps {v}", spec_case(f"fps: {v}\n" + TIMELINE, output="o.glb"), 1, "fps: expected")
      for v in (".nan", ".inf", "-.inf", "1.0e-30", "0", "-30")],
    *[(f"--fps {v}", spec_case(TIMELINE, "--fps", v, output="o.glb"), 2,
       "Invalid value for '--fps': expected frames per second in 0.001..1e+06")
      for v in ("nan", "inf", "-inf", "1e-30", "0", "-30", "1e9")],
    ("--fps nan on a motion", args_case("pose", "tiny", "m.npz", "-o", "o.glb", "--fps", "nan"),
     2, "'--fps'"),
    ("--fps text", spec_case(TIMELINE, "--fps", "fast", output="o.glb"), 2, "--fps"),
    *[(f"--frames {v!r}", spec_case(TIMELINE, "--frames", v, output="o.glb"), 1, "--frames")
      for v in (" ", "a:b", "1:2:3:4", "1.5", "\u0663", "9" * 5000, "::0", "1::-1", "0x10")],
    ("--frames none selected", spec_case(TIMELINE, "--frames", "50:60", output="o.glb"), 1,
     "--frames selects no frame"),
    ("tagged timestamp", spec_case("betas: [!!timestamp 2001-13-45]\n"), 1, "YAML error"),
    ("tagged float", spec_case("betas: [!!float abc]\n"), 1, "YAML error"),
    ("python tag", spec_case("betas: !!python/object/apply:os.system [echo hi]\n"), 1,
     "YAML syntax error"),
    ("unhashable key", spec_case("pose: {? [1, 2]: [0, 0, 0]}\n"), 1, "s.yaml: line 1"),
    ("not utf-8", spec_case(b"pose: {head: [0, 0, 0]} \xff\xfe\n"), 1, "expected UTF-8"),
    ("top level list", spec_case("[1, 2]\n"), 1, "expected a mapping"),
    ("keyframes not a list", spec_case("keyframes: 3\n", output="o.glb"), 1, "keyframes:"),
    ("keyframe not a mapping", spec_case("keyframes: [3]\n", output="o.glb"), 1,
     "keyframes[0]: expected a mapping"),
    ("interpolation list", spec_case("interpolation: [a]\n" + TIMELINE, output="o.glb"), 1,
     "interpolation: expected slerp or step"),
    # degrees written without degrees: true
    ("degrees in spec", spec_case("pose: {head: [0, 90, 0]}\n"), 1,
     "90, which looks like degrees: add `degrees: true`"),
    ("degrees in euler", spec_case("pose: {head: {euler: [0, 0, -45], order: XYZ}}\n"), 1,
     "pose.head.euler: expected radians"),
    ("degrees in keyframe", spec_case("keyframes: [{time: 0, pose: {head: {axis_angle: [30, 0,"
                                      " 0]}}}]\n", output="o.glb"), 1,
     "keyframes[0].pose.head.axis_angle: expected radians"),
    ("degrees in ik start", spec_case("pose: {left_elbow: [0, 0, 20]}\nik: {targets: "
                                      "{left_wrist: [0.3, 1, 0]}}\n"), 1,
     "pose.left_elbow: expected radians"),
    ("degrees in ik keyframe", spec_case("keyframes: [{time: 0, pose: {neck: [7, 0, 0]}, ik: "
                                         "{targets: {left_wrist: [0.3, 1, 0]}}}]\n",
                                         output="o.glb"), 1, "keyframes[0].pose.neck"),
    # output templates: bad usage of -o (exit 2)
    *[(f"pose template {t}", spec_case(TIMELINE, output=t), 2, why) for t, why in [
        ("f_{frame.__class__}.obj", "attribute or index access"),
        ("f_{frame[0]}.obj", "attribute or index access"),
        ("f_{frame!r}.obj", "conversion"),
        ("f_{frame!z}.obj", "conversion"),
        ("f_{frame:{x}}.obj", "nested field"),
        ("f_{frame:100000000d}.obj", "exceeds 32"),
        ("f_{frame:.100000000}.obj", "exceeds 32"),
        ("f_{frame:s}.obj", "does not apply"),
        ("f_{frame:q}.obj", "not a format spec"),
        ("f_{x}.obj", "unknown template field {x}"),
        ("f_{}.obj", "expected a field name"),
        ("f_{0}.obj", "expected a field name"),
        ("f_{frame.obj", "malformed"),
        ("f_}.obj", "malformed"),
    ]],
    *[(f"batch template {t}", spec_case(SPEC, output=t, command="batch"), 2, why) for t, why in [
        ("{stem.__class__}.obj", "attribute or index access"),
        ("{stem.__init__.__globals__}.obj", "attribute or index access"),
        ("{index[0]}.obj", "attribute or index access"),
        ("{stem!z}.obj", "conversion"),
        ("{stem!r}.obj", "conversion"),
        ("{stem:{x}}.obj", "nested field"),
        ("{stem:>100000000}.obj", "exceeds 32"),
        ("{stem:d}.obj", "{stem} is text"),
        ("{stme}.obj", "did you mean stem"),
    ]],
    # names and messages
    ("newline in a name", args_case("pose", "tiny", "a\nposecli: error: forged.yaml", "-o",
                                    "out.obj"), 1, "a\\nposecli: error: forged.yaml"),
    ("ansi in a name", args_case("pose", "tiny", "\x1b[31mred.yaml", "-o", "out.obj"), 1,
     "\\x1b[31mred.yaml"),
    ("newline in a list entry", args_case("batch", "tiny", "--from-list", "l.txt", "-o",
                                          "{stem}.obj", files={"l.txt": "a\tb.yaml\n"}), 1,
     "a\\tb.yaml"),
    ("dash in a list", args_case("batch", "tiny", "--from-list", "l.txt", "-o", "{stem}.obj",
                                 files={"l.txt": "s.yaml\n-\n", "s.yaml": SPEC}), 1,
     "l.txt: line 2: expected a file path, found '-'"),
    ("huge key", spec_case("pose:\n  ? " + "q" * 5_000_000 + "\n  : [0, 0, 0]\n"), 1,
     "unknown joint 'qqqq"),
    ("huge string value", spec_case("betas: ['" + "v" * 5_000_000 + "']\n"), 1,
     "betas[0]: expected a number, found the string 'vvv"),
    ("escape in a key", spec_case('pose: {"\\e[2J\\n\\u202e": [0, 0, 0]}\n'), 1,
     "unknown joint '\\x1b[2J\\n\\u202e'"),
    ("unknown model with newline", args_case("pose", "ti\nny", "s.yaml", "-o", "out.obj",
                                             files={"s.yaml": SPEC}), 1, "ti\\nny: no such"),
    # BVH counts and numbers: ASCII digits only, every defect with its line
    ("bvh channel count in superscript", bvh_case("CHANNELS 6", "CHANNELS \u2076"), 1,
     "m.bvh: line 5: CHANNELS: expected a count from 0 to 6, found '\u2076'"),
    ("bvh frame count in superscript", bvh_case("Frames: 2", "Frames: \u00b2", "latin-1"), 1,
     "m.bvh: line 12: Frames: expected a whole number, found '\u00b2'"),
    ("bvh frame value 1e999", bvh_case("0 91 0 0", "0 1e999 0 0"), 1,
     "m.bvh: line 15: frame 1: expected a finite number, found '1e999'"),
    # usage
    ("missing argument", args_case("pose"), 2, "Missing argument"),
    ("unknown option", args_case("pose", "tiny", "s.yaml", "-o", "x.obj", "--bogus"), 2,
     "No such option"),
]


# One case of each class also runs in a real subprocess under the memory limit (a process
# start costs most of a second on a loaded machine); the whole table runs in-process through
# click's runner, and the inputs too big to hold twice run in subprocesses only.
SUBPROCESS = {
    "yaml nesting 500", "yaml nesting 5000", "json lines nesting", "spec transl 5000 digits",
    "ik max_iterations 5000 digits", "json lines 5000 digits", "/dev/zero as spec",
    "/dev/zero as list", "100 MB comment", "20 MB list", "alias bomb top level",
    "alias bomb under pose", "fps 1e9", "frames times joints", "time 1e12", "--fps 1e9",
    "--fps nan", "degrees in spec",
    "pose template f_{frame.__class__}.obj", "batch template {stem!z}.obj", "newline in a name",
    "dash in a list", "huge key", "huge string value", "missing argument",
    "bvh channel count in superscript", "bvh frame count in superscript", "bvh frame value 1e999",
}
BIG = {"100 MB comment", "20 MB list", "huge key", "huge string value", "/dev/zero as spec",
       "/dev/zero as list"}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """The subprocess cases run once, a few at a time -> {id: (process, folder, files)}."""
    def one(case):
        name, build, _, _ = case
        folder = tmp_path_factory.mktemp("hostile")
        args, stdin, env = build(folder)
        before = set(os.listdir(folder))
        return name, (posecli(args, folder, stdin=stdin, env=env), folder, before)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(one, [c for c in CASES if c[0] in SUBPROCESS]))


def assert_one_error(proc, code, text, folder=None, before=()):
    err = proc.stderr.decode("utf-8", "replace")
    lines = err.splitlines()
    assert proc.returncode == code, err[:2000]
    assert len(lines) == 1, err[:2000]
    assert lines[0].startswith("posecli: error: "), lines[0][:500]
    assert len(lines[0]) <= 700, len(lines[0])
    assert "Traceback" not in err and "Warning" not in err
    assert "\x1b" not in err and "\r" not in err
    assert text in lines[0], lines[0][:500]
    if folder is not None:
        assert set(os.listdir(folder)) == set(before), "a file was created"


@pytest.mark.parametrize(("name", "code", "text"),
                         [(c[0], c[2], c[3]) for c in CASES if c[0] in SUBPROCESS],
                         ids=[c[0] for c in CASES if c[0] in SUBPROCESS])
def test_hostile_input_gets_one_line_in_a_subprocess(results, name, code, text):
    proc, folder, before = results[name]
    assert_one_error(proc, code, text, folder, before)


class _Result:
    def __init__(self, result) -> None:
        self.returncode, self.stderr = result.exit_code, result.stderr_bytes or b""
        self.exception = result.exception


@pytest.mark.parametrize(("build", "code", "text"),
                         [c[1:] for c in CASES if c[0] not in BIG],
                         ids=[c[0] for c in CASES if c[0] not in BIG])
def test_hostile_input_gets_one_line(runner, tmp_path, monkeypatch, build, code, text):
    from posecli.cli.app import cli

    monkeypatch.chdir(tmp_path)
    args, stdin, env = build(tmp_path)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    before = set(os.listdir(tmp_path))
    result = _Result(runner.invoke(cli, args, input=stdin))
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        repr(result.exception)
    assert_one_error(result, code, text, tmp_path, before)


def test_endless_fifo_as_spec_stops_at_the_text_limit(tmp_path):
    fifo = tmp_path / "endless.yaml"
    os.mkfifo(fifo)
    stop = threading.Event()

    def feed() -> None:
        try:
            with open(fifo, "wb") as handle:
                chunk = b"# endless\n" * 10_000
                while not stop.is_set():
                    handle.write(chunk)
        except (BrokenPipeError, OSError):
            pass

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    try:
        proc = posecli(["pose", "tiny", str(fifo), "-o", "out.obj"], tmp_path,
                       env={"POSECLI_MAX_TEXT_BYTES": str(4 << 20)})
    finally:
        stop.set()
        writer.join(timeout=10)
    assert_one_error(proc, 1, "more than 4,194,304 bytes")
    assert not (tmp_path / "out.obj").exists()


def test_endless_stdin_stream_stops_at_the_text_limit(tmp_path):
    proc = posecli(["pose", "tiny", "-", "-o", "out.obj"], tmp_path, stdin=b"#" * (3 << 20),
                   env={"POSECLI_MAX_TEXT_BYTES": str(1 << 20)})
    assert_one_error(proc, 1, "<stdin>: more than 1,048,576 bytes")


@pytest.mark.parametrize("args", [["models"], ["pose", "tiny", "s.yaml", "-o", "-", "-f", "obj"],
                                  ["info", "tiny"]])
def test_closed_stdout_is_quiet(tmp_path, args):
    (tmp_path / "s.yaml").write_text(SPEC)
    proc = posecli(args, tmp_path, close_stdout=True)
    err = proc.stderr.decode()
    assert proc.returncode in (0, 1), err
    assert "Traceback" not in err and len(err.splitlines()) <= 1
    assert sorted(os.listdir(tmp_path)) == ["s.yaml"]


def test_good_inputs_still_work_under_the_same_bounds(tmp_path):
    """The bounds are far above real inputs: literal braces, a wide-enough format, degrees
    given as degrees, radians near 2 pi, an alias used a few times all pass."""
    (tmp_path / "t.yaml").write_text(
        "degrees: false\nkeyframes:\n  - {time: 0, pose: {head: &r [0, 6.2, 0]}}\n"
        "  - {time: 0.05, pose: {head: *r, neck: {euler: [0, 90, 0], order: XYZ, degrees: "
        "true}}}\n")
    proc = posecli(["pose", "tiny", "t.yaml", "-o", "{{x}}_{frame:04d}.obj"], tmp_path)
    assert proc.returncode == 0, proc.stderr.decode()
    assert proc.stderr == b""
    assert sorted(os.listdir(tmp_path)) == ["t.yaml"] + [f"{{x}}_{k:04d}.obj" for k in (0, 1)]


def test_syntax_errors_keep_line_and_column_and_suggestions(tmp_path):
    (tmp_path / "a.yaml").write_text("pose:\n  head: [0, 0\n")
    proc = posecli(["pose", "tiny", "a.yaml", "-o", "o.obj"], tmp_path)
    assert_one_error(proc, 1, "a.yaml: line 3, column 1: YAML syntax error")
    (tmp_path / "b.yaml").write_text("pose: {left_elbo: [0, 0, 0]}\n")
    proc = posecli(["pose", "tiny", "b.yaml", "-o", "o.obj"], tmp_path)
    assert_one_error(proc, 1, "did you mean left_elbow")
    proc = posecli(["batch", "tiny", "-", "-o", "{index}.obj"], tmp_path,
                   stdin=b'{"pose": {}}\n{"pose": [1,}\n')
    assert_one_error(proc, 1, "<stdin>: line 2, column 13: JSON syntax error")


@pytest.mark.parametrize("address", ["garbage", "tcp://host", "tcp://h:99999", "tcp://h:0",
                                     "http://h:8786", "tcp://:8786", "tcp://h:87\n86"])
def test_scheduler_address_is_checked_before_dask(runner, address):
    import click

    from posecli.cli.options import scheduler_address

    @click.command()
    @click.option("--scheduler", callback=scheduler_address)
    def command(scheduler):
        click.echo(scheduler)

    result = runner.invoke(command, ["--scheduler", address])
    assert result.exit_code == 2 and "expected an address tcp://HOST:PORT" in result.output
    good = runner.invoke(command, ["--scheduler", "tcp://10.0.0.2:8786"])
    assert good.exit_code == 0 and good.output == "tcp://10.0.0.2:8786\n"


def test_builtin_name_is_not_shadowed_by_a_folder(tmp_path):
    (tmp_path / "tiny").mkdir()
    (tmp_path / "s.yaml").write_text(SPEC)
    proc = posecli(["pose", "tiny", "s.yaml", "-o", "o.obj"], tmp_path)
    assert proc.returncode == 0, proc.stderr.decode()
    assert (tmp_path / "o.obj").exists()
    proc = posecli(["pose", "./tiny", "s.yaml", "-o", "p.obj"], tmp_path)
    assert_one_error(proc, 1, "./tiny: expected a model file, found a folder")


def _model_with_names(path: Path, names: list[str]) -> Path:
    from posecli.model.synthetic import random_model_arrays

    arrays = random_model_arrays(20, len(names), 2, seed=3)
    arrays["joint_names"] = np.array(names)
    np.savez(path, **arrays)
    return path


def test_info_escapes_names(tmp_path):
    names = ["root", "evil\x1b[31m\nsecond line", "com,ma \"quoted\""]
    model = _model_with_names(tmp_path / "m.npz", names)
    proc = posecli(["info", str(model)], tmp_path)
    assert proc.returncode == 0, proc.stderr.decode()
    out = proc.stdout.decode()
    assert "\x1b" not in out and "second line" not in out.splitlines()[-1].strip()[:11]
    assert "evil\\x1b[31m\\nsecond line" in out
    assert not any(line.startswith("second line") for line in out.splitlines())


def test_joints_csv_quotes_names(tmp_path):
    names = ["root", "a,b", 'say "hi"', "two\nlines"]
    model = _model_with_names(tmp_path / "m.npz", names)
    (tmp_path / "s.yaml").write_text("pose: {}\n")
    proc = posecli(["pose", str(model), "s.yaml", "-o", "o.obj", "--joints", "j.csv"], tmp_path)
    assert proc.returncode == 0, proc.stderr.decode()
    with open(tmp_path / "j.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["name", "x", "y", "z"]
    assert [r[0] for r in rows[1:]] == names
    assert all(len(r) == 4 and all(np.isfinite(float(v)) for v in r[1:]) for r in rows[1:])


def test_export_points_csv_round_trips_any_name():
    from posecli.writers.points import export_points

    names = ["plain", ",", '"', '""', "a\r\nb", " lead", "trail ", "ünï"]
    points = np.arange(len(names) * 3, dtype=np.float64).reshape(-1, 3) / 7
    text = export_points(names, points, "csv").decode()
    rows = list(csv.reader(io.StringIO(text, newline="")))
    assert [r[0] for r in rows[1:]] == names
    np.testing.assert_allclose(np.array([[float(v) for v in r[1:]] for r in rows[1:]]), points,
                               rtol=1e-8)


def test_ik_report_lines_escape_target_names(tmp_path):
    (tmp_path / "s.yaml").write_text('ik: {targets: {"evil\\e[2J\\nposecli: error: x": {joint: '
                                     'left_wrist, position: [0.3, 1, 0]}}}\n')
    proc = posecli(["pose", "tiny", "s.yaml", "-o", "o.obj"], tmp_path)
    err = proc.stderr.decode()
    assert proc.returncode == 0, err
    assert "\x1b" not in err and not any(line.startswith("posecli: error")
                                         for line in err.splitlines())
    assert "evil\\x1b[2J\\nposecli: error: x" in err


def test_one_line_escapes_and_cuts():
    from posecli.cli.app import MESSAGE_CHARS, one_line

    for char in ["\n", "\r", "\x1b", "\x00", "\x7f", "\x85", "\u2028", "\u202e", "\udcff"]:
        text = one_line(f"a{char}b")
        assert text.isprintable() and text.startswith("a\\") and text.endswith("b")
    assert one_line("plain é") == "plain é"
    long = one_line("x" * 10_000_000)
    assert len(long) == MESSAGE_CHARS and long.endswith("...")


def _expanded(value) -> tuple[int, int]:
    """Plain count of a built document: nodes (every key and value, shared parts as often as
    they are used) and nesting depth."""
    if isinstance(value, dict):
        parts = [_expanded(x) for kv in value.items() for x in kv]
    elif isinstance(value, list):
        parts = [_expanded(x) for x in value]
    else:
        return 1, 0
    return 1 + sum(n for n, _ in parts), 1 + max((d for _, d in parts), default=0)


def _random_document(rng, depth=0, shared=None):
    shared = [] if shared is None else shared
    roll = rng.random()
    if depth > 4 or roll < 0.3:
        return int(rng.integers(0, 100)) if roll < 0.15 else f"s{int(rng.integers(0, 9))}"
    if shared and roll < 0.45:
        return shared[int(rng.integers(0, len(shared)))]  # dumped as an alias
    if roll < 0.7:
        value = [_random_document(rng, depth + 1, shared) for _ in range(rng.integers(0, 4))]
    else:
        value = {f"k{i}": _random_document(rng, depth + 1, shared)
                 for i in range(rng.integers(0, 4))}
    shared.append(value)
    return value


@pytest.mark.parametrize("loader", ["C", "pure"])
def test_bounds_count_nodes_and_depth_as_the_built_document(monkeypatch, loader):
    import yaml

    from posecli import textdocs

    if loader == "pure":
        monkeypatch.setattr(textdocs, "_loader", lambda: yaml.SafeLoader)
    rng = np.random.default_rng(7)
    aliased = 0
    for _ in range(300):
        doc = {"root": _random_document(rng)}
        text = yaml.safe_dump(doc)
        aliased += "*id" in text
        assert textdocs.measure(text) == _expanded(yaml.safe_load(text)), text
    assert aliased > 30  # the documents do share parts


def test_bounds_hold_with_the_pure_python_loader(monkeypatch):
    import yaml

    from posecli import textdocs
    from posecli.errors import PosecliError

    monkeypatch.setattr(textdocs, "_loader", lambda: yaml.SafeLoader)
    for text, message in [(alias_bomb(), "more than 1,000,000 nodes"),
                          ("a: " + nest(3000) + "\n", "<t>: a[0][0]"),
                          ("a: [1, " + "9" * 5000 + "]\n", "a[1]: expected a number"),
                          ("a: [1, 2\n", "<t>: line 2, column 1: YAML syntax error")]:
        with pytest.raises(PosecliError, match=message.replace("[", r"\[")):
            textdocs.load_yaml(text, "<t>")


@pytest.mark.parametrize("spec", ["s.yaml", "bad.yaml"])
def test_no_warning_reaches_stderr_even_in_development_mode(tmp_path, spec):
    (tmp_path / "s.yaml").write_text(TIMELINE)
    (tmp_path / "bad.yaml").write_text("pose: {head: [0, 90, 0]}\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "PYTHONWARNINGS": "always"}
    proc = subprocess.run([sys.executable, "-X", "dev", "-W", "always", "-m", "posecli", "pose",
                           "tiny", spec, "-o", "o_{frame}.obj"], cwd=tmp_path,
                          capture_output=True, env=env, timeout=TIMEOUT,
                          preexec_fn=_bounded())
    if spec == "s.yaml":
        assert proc.returncode == 0 and proc.stderr == b"", proc.stderr.decode()
    else:
        assert_one_error(proc, 1, "looks like degrees")


def test_closed_stdin_is_one_line(tmp_path):
    def close_stdin() -> None:
        _bounded()()
        os.close(0)

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    for args in (["pose", "tiny", "-", "-o", "o.obj"], ["batch", "tiny", "--from-list", "-",
                                                       "-o", "{stem}.obj"]):
        proc = subprocess.run([sys.executable, "-m", "posecli", *args], cwd=tmp_path,
                              capture_output=True, env=env, timeout=TIMEOUT,
                              preexec_fn=close_stdin, stdin=None)
        assert_one_error(proc, 1, "<stdin>: standard input is closed")


@pytest.mark.parametrize("address", ["garbage", "tcp://host", "tcp://h:99999", "tcp://:80",
                                     "http://h:8786", "tcp://h:8786\nposecli: error: x"])
def test_scheduler_address_refused_before_dask(tmp_path, address):
    from click.testing import CliRunner

    from posecli.cli import cli

    spec = tmp_path.parent / "wave.yaml"
    spec.write_text("pose: {}\n")
    result = CliRunner().invoke(cli, ["batch", "tiny", str(spec),
                                      "-o", str(tmp_path / "{stem}.obj"), "--scheduler", address])
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("posecli: error:") and "--scheduler" in lines[0]
    assert not list(tmp_path.iterdir())

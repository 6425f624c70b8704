"""Generated code is readable where it runs: tracebacks show its lines, every generator registers."""

from __future__ import annotations

import linecache
import traceback

import pytest

from firmware_py import generated
from firmware_py.align import SampleAligner
from firmware_py.codec import FrameCodec
from firmware_py.measurement import Measurement
from vcan_sim.frames import build_packers, load_database


def _generated_frame(tb: traceback.StackSummary) -> traceback.FrameSummary:
    """The innermost frame of a traceback that ran generated code."""
    frames = [f for f in tb if f.filename.startswith("<torquecomp-generated")]
    assert frames, [f.filename for f in tb]
    return frames[-1]


def test_a_traceback_inside_a_decoder_shows_the_generated_line(codec: FrameCodec) -> None:
    rx = next(rx for rx in codec.rx.values() if rx.name == "ENG_1")
    decoder = codec.decoders[rx.key]
    with pytest.raises(TypeError) as caught:
        decoder("8 chars!", 0.0)  # a str where bytes belong: from_bytes raises
    text = "".join(traceback.format_exception(caught.value))
    line = rx.source.splitlines().index('    le = from_bytes(data, "little")') + 1
    # its file name: "<torquecomp-generated decode ENG_1>", with " #n" when another source for
    # ENG_1 (another contract's, an unwatched codec's) was compiled first in this process
    filename = decoder.__code__.co_filename
    assert filename.startswith("<torquecomp-generated decode ENG_1") and filename.endswith(">")
    assert f'File "{filename}", line {line}, in decode' in text
    assert 'le = from_bytes(data, "little")' in text
    linecache.checkcache()  # what a debugger or the traceback module calls first: the entry stays
    frame = _generated_frame(traceback.extract_tb(caught.value.__traceback__))
    assert frame.lineno is not None
    assert linecache.getline(frame.filename, frame.lineno).strip() == 'le = from_bytes(data, "little")'
    assert rx.source.splitlines()[frame.lineno - 1].strip() == frame.line


def test_a_fault_injected_into_a_decoders_constants_is_shown_at_its_line(
    codec: FrameCodec, build_frame
) -> None:
    """The decoder's constants are its module's globals: a table replaced by None fails at the
    line that subscripts it, and the traceback shows that line of the generated source."""
    key, data = build_frame("MOT_1", {"MotSpeed": 1000.0, "MotTrq": 10.0})
    decoder = codec.decoders[key]
    decoder.__globals__["values1"] = None
    try:
        decoder(data, 0.0)
    except TypeError:
        text = traceback.format_exc()
    else:
        pytest.fail("the injected fault did not raise")
    filename = decoder.__code__.co_filename
    assert filename.startswith("<torquecomp-generated decode MOT_1") and f'"{filename}"' in text
    assert "v1 = values1[" in text


def test_every_generator_registers_its_source(codec: FrameCodec) -> None:
    """Decoders, encoders, the timeout check, the aligner and the simulator's packers: each
    function's code names a registered source equal to what the generator kept or produced."""
    functions = [(f, "decode", name) for name, f in ((rx.name, rx.decode) for rx in codec.rx.values())]
    functions += [(tx.encode, "encode", tx.name) for tx in codec.tx]
    functions.append((codec.timeout_check, "timeout-check", ""))
    functions.append((SampleAligner(0.01).align, "align", ""))
    functions += [(p._pack, "pack", name) for name, p in build_packers(load_database()).items()]
    for function, kind, name in functions:
        assert function is not None
        registered = generated.source_of(function)
        assert registered is not None, (kind, name)
        assert (registered.kind, registered.name) == (kind, name)
        assert linecache.getlines(registered.filename) == registered.source.splitlines(keepends=True)
        assert registered in generated.sources(kind, name)
    for rx in codec.rx.values():
        assert rx.decode is not None
        assert generated.source_of(rx.decode).source == rx.source  # type: ignore[union-attr]


def test_a_traceback_inside_the_aligner_shows_the_generated_line() -> None:
    aligner = SampleAligner(0.01)
    src, dst = Measurement(), Measurement()
    src.engine_speed_t_s = "late"  # type: ignore[assignment]  # a wrong type in a sample time
    with pytest.raises(TypeError) as caught:
        aligner.align(src, 1.0, dst)
    frame = _generated_frame(traceback.extract_tb(caught.value.__traceback__))
    assert frame.filename == "<torquecomp-generated align>"
    assert frame.line == "span = tg - pt0"


def test_the_same_source_is_registered_once_and_another_under_a_new_name() -> None:
    source = "def f():\n    return 1\n"
    a = generated.compile_source(source, "test", "same", {})["f"]
    b = generated.compile_source(source, "test", "same", {})["f"]
    c = generated.compile_source("def f():\n    return 2\n", "test", "same", {})["f"]
    assert a.__code__.co_filename == b.__code__.co_filename == "<torquecomp-generated test same>"
    assert c.__code__.co_filename == "<torquecomp-generated test same #2>"
    assert [s.source for s in generated.sources("test", "same")] == [source, "def f():\n    return 2\n"]
    assert (a(), c()) == (1, 2)

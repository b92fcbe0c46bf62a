"""Errors are exceptions with exit codes all the way: a worker's error comes back as the
exception it raised (pickled), every DoraemonError pickles, an undecodable image is an input
error."""

from __future__ import annotations

import pickle
from types import SimpleNamespace

import pytest

from doraemon_replay.errors import EXIT_INPUT, DoraemonError, InputError
from doraemon_replay.runtime.executor import ProcessExecutor, SerialExecutor, each


def _every_error_class() -> list[type[DoraemonError]]:
    import importlib
    import pkgutil

    import doraemon_replay

    for mod in pkgutil.walk_packages(doraemon_replay.__path__, "doraemon_replay."):
        if not mod.name.startswith(("doraemon_replay.sim", "doraemon_replay.viz")):
            importlib.import_module(mod.name)
    found, todo = [], [DoraemonError]
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return found


def test_every_doraemon_error_pickles_with_its_message_exit_code_and_attributes():
    classes = _every_error_class()
    assert len(classes) > 10
    for cls in classes:
        exc = cls.__new__(cls)
        Exception.__init__(exc, f"{cls.__name__} at step 3")
        exc.detail = {"step": 3}  # type: ignore[attr-defined]
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is cls and str(back) == str(exc)
        assert back.exit_code == exc.exit_code and back.detail == {"step": 3}


def _task(n: int) -> int:
    from doraemon_replay.vlm.cache import CacheMiss
    from doraemon_replay.vlm.types import VlmRequest

    if n == 1:  # an error whose constructor takes no message
        raise CacheMiss(VlmRequest(role="exec", model="m", prompt="p", step=4), "k" * 64, None)
    if n == 2:
        raise ValueError("a bug")
    return n * 10


@pytest.mark.parametrize("executor", [SerialExecutor(), ProcessExecutor(2)],
                         ids=["serial", "processes"])
def test_a_workers_error_comes_back_as_the_exception_and_the_others_go_on(executor):
    from doraemon_replay.vlm.cache import CacheMiss

    out = dict(each(executor, _task, [0, 1, 3]))
    assert out[0] == 0 and out[2] == 30  # by index
    err = out[1]
    assert isinstance(err, CacheMiss) and err.exit_code == 1 and "step 4, role exec" in str(err)
    assert err.request.step == 4
    with pytest.raises(ValueError, match="a bug"):  # a bug is not carried: it ends the run
        dict(each(executor, _task, [0, 2]))


def test_an_image_that_does_not_decode_is_an_input_error_not_a_crash():
    from doraemon_replay.log.reader import decode_compressed, decode_raw

    with pytest.raises(InputError, match=r"does not decode.*doraemon doctor"):
        decode_compressed(b"not a png", rgb=True)
    foreign = SimpleNamespace(encoding="bgr16", height=2, width=2, step=8, data=b"\0" * 16)
    with pytest.raises(InputError, match="'bgr16' is not one this toolkit writes") as exc:
        decode_raw(foreign)
    assert exc.value.exit_code == EXIT_INPUT
    short = SimpleNamespace(encoding="16UC1", height=2, width=2, step=4, data=b"\0" * 6)
    with pytest.raises(ValueError, match="holds 6 bytes"):  # still a ValueError for old callers
        decode_raw(short)

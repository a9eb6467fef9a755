"""The scoped small-pages policy: off inside, restored after, nested and across threads."""

from __future__ import annotations

import threading

import pytest

from crackwatch.daemon.alpha import pages
from crackwatch.daemon.alpha.pages import small_pages, with_small_pages

pytestmark = pytest.mark.skipif(pages._SET_ADVICE is None, reason="numpy has no page switch")


def _advice() -> bool:
    """numpy's current advice (read through the switch, which returns the old value)."""
    current = pages._SET_ADVICE(True)
    pages._SET_ADVICE(current)
    return bool(current)


@pytest.fixture(params=[True, False])
def initial(request: pytest.FixtureRequest) -> bool:
    before = pages._SET_ADVICE(request.param)
    yield request.param
    pages._SET_ADVICE(before)


def test_off_inside_and_restored_after(initial: bool) -> None:
    with small_pages():
        assert _advice() is False
        with small_pages():
            assert _advice() is False
        assert _advice() is False
    assert _advice() is initial


def test_restored_after_an_exception(initial: bool) -> None:
    with pytest.raises(ValueError), small_pages():
        raise ValueError("boom")
    assert _advice() is initial


def test_off_while_any_thread_is_inside(initial: bool) -> None:
    inside, release = threading.Event(), threading.Event()

    def hold() -> None:
        with small_pages():
            inside.set()
            release.wait(10)

    worker = threading.Thread(target=hold)
    worker.start()
    assert inside.wait(10)
    # This caller leaves first: the other thread is still inside, so the advice stays off.
    with small_pages():
        pass
    assert _advice() is False
    release.set()
    worker.join(10)
    assert _advice() is initial


def test_decorator_keeps_the_result_and_name() -> None:
    @with_small_pages
    def add(a: int, b: int) -> int:
        """Sum."""
        assert _advice() is False
        return a + b

    assert add(2, 3) == 5
    assert add.__name__ == "add" and add.__doc__ == "Sum."

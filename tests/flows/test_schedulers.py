
import pytest
from fresh_python import fresh_python


@pytest.mark.parametrize("name", ["synchronous", "threads", "processes"])
def test_a_local_scheduler_is_dasks_own_function_of_that_name(name):
    from dask.base import named_schedulers

    from flows.schedulers import scheduler_context

    with scheduler_context(name) as kw:
        assert kw["scheduler"] is named_schedulers[name]


def test_computing_on_the_threads_imports_no_distributed():
    """A named local scheduler is handed to dask as its function: dask then
    does not import ``distributed`` to look for a current Client (about a
    third of a second of every run's start-up)."""
    code = ("import sys, dask\n"
            "from flows.schedulers import compute, scheduler_context\n"
            "with scheduler_context('threads') as kw:\n"
            "    got = compute([dask.delayed(sum)([1, 2]), dask.delayed(len)('abc')], **kw)\n"
            "print(got, 'distributed' in sys.modules)")
    res = fresh_python(code)
    assert res.stdout.strip() == "(3, 3) False"

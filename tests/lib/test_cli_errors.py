"""The CLIs' error handler (``kagt_jax.cli``): a user error is one line and exit 2; an error
from below (jax's own ``ValueError`` included) is an internal error, exit 1, with the
``--debug`` hint (issue 50, defect 4: every ``ValueError`` used to exit 2)."""

import jax.numpy as jnp
import pytest

from kagt_jax.cli import describe, run_cli
from kagt_jax.config import Config, validate
from kagt_jax.errors import DataError, UserError, WeightsError


def _jax_value_error() -> ValueError:
    try:
        jnp.linspace(0.0, 1.0, -1)  # jax raises a plain ValueError
    except ValueError as e:
        return e
    raise AssertionError("jax accepted a negative count")


def test_a_value_error_from_jax_is_internal(capsys):
    e = _jax_value_error()
    assert type(e) is ValueError
    msg, code = describe(e)
    assert code == 1 and msg.startswith("internal error (ValueError")

    def main(argv):
        raise e

    assert run_cli(main, []) == 1
    err = capsys.readouterr().err
    assert "internal error" in err and "--debug" in err
    with pytest.raises(ValueError):
        run_cli(main, ["--debug"])  # the traceback, for the report


@pytest.mark.parametrize("exc", [UserError("--samples must be >= 1"),
                                 DataError("a.txt, line 3: 3 columns"),
                                 WeightsError("no such model 'x'")])
def test_the_users_errors_are_one_line_and_exit_2(exc, capsys):
    def main(argv):
        raise exc

    assert run_cli(main, []) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: {exc}" and "--debug" not in err


def test_a_bad_config_value_is_a_user_error():
    with pytest.raises(UserError) as info:
        validate(Config().replace(train={"epochs": 0}))
    assert describe(info.value)[1] == 2

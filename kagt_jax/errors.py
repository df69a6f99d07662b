"""The errors a user can cause, in one light module (layer 0, no JAX): the CLIs' error
handler (``kagt_jax.cli``) maps them to one-line messages without importing the layers
that raise them, so a refused command line answers before JAX is loaded. Each class is
also reachable where it is raised (``kagt_jax.data.DataError``,
``kagt_jax.model.weights.WeightsError``, ``kagt_jax.training.loop.TrainingDiverged``).
"""


class UserError(ValueError):
    """Input the user can fix: a config value, an argument, an array of the wrong shape. The
    CLIs report it as one line with exit code 2; a plain ``ValueError`` from below (jax,
    numpy) is an internal error (exit 1, with the ``--debug`` hint)."""


class DataError(UserError):
    """Bad or missing trajectory data; the message names the file, line or split."""


class WeightsError(UserError):
    """Weights (a .npz, a run folder, a named model) that cannot be used."""


class TrainingDiverged(RuntimeError):
    """A non-finite loss; the message names the epoch and step."""


def first_line(e: BaseException, limit: int = 400) -> str:
    """The first line of an exception's message, at most ``limit`` characters (its type's
    name when the message is empty): how a user-facing error quotes the library below."""
    text = str(e).strip()
    return text.splitlines()[0][:limit] if text else type(e).__name__

"""Typed exceptions of qafttc-mav."""


class QafttcError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(QafttcError):
    """A configuration file is missing, malformed, or has an unknown/missing/invalid key.

    The message always names the file and the key.
    """

    MAX_KEY, MAX_PROBLEM = 80, 400      # characters shown: a hostile file cannot make a huge line

    def __init__(self, path, key, problem):
        self.path = str(path)
        self.key = key
        self.problem = problem
        super().__init__(f"{self.path}: key '{_cut(str(key), self.MAX_KEY)}': "
                         f"{_cut(str(problem), self.MAX_PROBLEM)}")


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


class LockstepTimeout(QafttcError):
    """A lockstep peer did not answer within the timeout."""


class ProcessFailed(QafttcError):
    """A child process (SITL or companion) exited early or could not start."""


class UsageError(QafttcError):
    """Options that are valid one by one but not together (one line, exit 2)."""

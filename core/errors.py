"""The one exception family of sportreg.

Every domain error (bad input file, bad parameter, inconsistent skeleton) is a
``SportregError`` so that the add-on operators can report it and the batch can
exit non-zero with its message. Messages name the file or parameter at fault.
"""


class SportregError(Exception):
    """Base class of all sportreg domain errors."""


class InputFileError(SportregError):
    """An input file is missing, unreadable, or does not hold what is needed."""

    def __init__(self, path, problem):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ParameterError(SportregError):
    """A parameter or array argument has an invalid value or shape."""


class SkeletonMismatchError(SportregError):
    """Two skeletons (or a skeleton and a body model) do not correspond."""

"""The one error type of trainer.data: bad or missing input data (message names file and problem)."""


class DataError(ValueError):
    """Bad training/evaluation data: a missing column or file, NaN depth, a size mismatch."""

"""Model verification and plant identification from measured runs (thesis §3.7, docs/identification.md).

Public API::

    from magman.identify import load_logs, read_csv, write_csv, from_run, verify, identify

    logs = load_logs(["latest"])                      # run folders (or csv_files=[...])
    check = verify(logs, window=0.5)                  # model from estimated states vs measurement
    result = identify(logs)                           # multiple-shooting fit with standard deviations
    result.public_params()                            # {name: {"value", "std", "bootstrap_std", "initial"}}
    print(toml_snippet(result))                       # what to paste into the platform file

Pieces: ``log`` (run-folder and CSV readers), ``windows`` (cutting, first state guesses),
``simulation`` (the exact model over all windows in lock step, the camera's exposure mean),
``fit`` (verification, the fit, covariance and bootstrap), ``diagnosis`` (which parameters the log
determines and why not), ``report`` (JSON, TOML, figures).
"""

from .fit import Identification, Verification, identify, verify
from .log import LogError, MeasuredLog, from_run, load_logs, read_csv, write_csv
from .parameters import DEFAULT_FIT, FIT_NAMES, PARAMETERS

__all__ = ["DEFAULT_FIT", "FIT_NAMES", "PARAMETERS", "Identification", "LogError", "MeasuredLog", "Verification",
           "from_run", "identify", "load_logs", "read_csv", "verify", "write_csv"]

"""One run pipeline: :func:`blockflow.simulate`'s options checked once, one dispatch table, local and
distributed runs.

* :mod:`.options`: :class:`RunOptions`, every option of a run, checked and frozen;
* :mod:`.dispatch`: what the run is (ODE or SDE, smooth or hybrid, one run or a batch, compiled or
  the reference) -> the runner, and the reason the backend was chosen;
* :mod:`.runners`: the runners, each handing the run to one solver;
* :mod:`.local`: a run in this process;
* :mod:`.distributed`: a batch split into chunks on an executor (:mod:`blockflow.distributed`).
"""

"""Bring your own recordings: ``prepare`` turns videos and time-stamped labels into A2A episodes.

A2A has no public copy, so a lab with its own robot, phone or drone footage makes episodes in the
authors' layout here, checked by the same validation ``run`` applies (docs/prepare.md)::

    python -m taravln_local.eval prepare --videos clips/ --labels labels.jsonl --output_path my_a2a
    python -m taravln_local.eval prepare --output_path my_a2a --check       # validate, write nothing

One concept per module:

- :mod:`.frames` -- what a player shows every 0.2 s, by presentation timestamp (PyAV, imported lazily:
  the package imports without the ``video`` extra);
- :mod:`.fit` -- that picture into 640x360, letterboxed or cropped;
- :mod:`.labels` -- the labels file (JSONL, or CSV with one row per segment) and its key checks;
- :mod:`.staging` -- an episode written beside the dataset, validated, then renamed into place;
- :mod:`.fingerprint` -- what an episode was made from, so an unchanged one is skipped;
- :mod:`.checks` -- the data layer's validation, faithful and strict, as one list of problems;
- :mod:`.prepare_summary` -- what was done, counted, and its one-line summary (the progress line is
  :mod:`taravln_local.progress`, shared with ``run``);
- :mod:`.command` -- ``PrepareConfig`` and the two commands;
- :mod:`.example` -- a generated video and labels to try it all with.
"""

"""``dualarm view``: both arms, the closest pair and dc in a browser, live or on replay.

* :mod:`dualarm.view.frames` — what is drawn at one instant (:class:`Frame`), from a log
  (:class:`LogFrames`) or from the monitor's status stream (:func:`frame_from_status`);
  numpy only.
* :mod:`dualarm.view.page` — the viser page (extra "view", imported when a page is made).
* :mod:`dualarm.cli.view` — the command (``register``) and its replay / live loops.

Stream format and page: docs/guides/view.md.


Nothing is imported here: ``dualarm`` builds its command line from
:mod:`dualarm.cli.view`, which must stay light until the command runs.
"""

"""Offline analysis: replay of one log or bag (:mod:`.replay`, :mod:`.bags`) and many
sessions on Dask (:mod:`.fleet`)."""

"""The commands: the ``ibl-dr`` parser (:mod:`ibl_dr.cli.main`, one subparser per command, each
handler imported only when its command runs) and one module per command (``offline``,
``estimate``, ``render``, ``evaluate``, ``study``, ``sequence``, ``replay``, ``demo``, ``bench``,
``preview``; ``info`` also holds ``solar`` and ``sun``), each with a ``command(args)``."""

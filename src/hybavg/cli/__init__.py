"""The ``hybavg`` command line: one module per subcommand (:mod:`.models`, :mod:`.simulate`,
:mod:`.returnmap`, :mod:`.analyze`, :mod:`.report`, :mod:`.continuation`, :mod:`.derive`,
:mod:`.sweep`), the shared argument helpers in :mod:`.common`, and the parser and error handling
in :mod:`.main`. The CLI only calls the library."""

from .main import main

__all__ = ["main"]

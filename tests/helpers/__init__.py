"""Code the tests share: import it by module (``from helpers.proc import Proc``); tests/README.md lists them.

tests/ is on ``sys.path`` because tests/conftest.py sits outside any package (pytest's default import mode).
"""

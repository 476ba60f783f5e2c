"""``python -m studies.verify.replay FILE...``: replay counterexamples (see :mod:`.counterexample`)."""
import sys

from studies.verify.counterexample import main, replay  # noqa: F401

if __name__ == "__main__":
    sys.exit(main())

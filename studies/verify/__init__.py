"""``eabs verify``: requirements TOML, batch verdicts, falsification, counterexamples, report."""

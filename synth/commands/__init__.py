"""One module per ``allsky`` verb, each with ``run(args) -> int``."""

"""Pure control math for pipebolt: no I/O, no web, no fieldbus. See docs/conventions.md."""

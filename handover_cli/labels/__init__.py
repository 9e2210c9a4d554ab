"""Handover labels and where they come from: `book` (the `LabelBook` over a feature store or a frames folder, its
journal `labels.json` written before the store and rolled forward on open, name resolution, and the CSV, option and
`--from` sources merged into one plan) and `server` with `static/` (the browser labeller: a standard-library HTTP
server and its one page). The `handover label` command itself is `stages/label.py`; nothing here imports it back."""

"""Handover labels and where they come from: `book` (the `LabelBook` over a feature store or a frames folder and
its journal, written before the store and rolled forward on open), `journal` (where a store's journal lives,
whose it is by the store id both record, and which of its labels a store is due),
`assignments` (the CSV, option and `--from` sources planned into one set of assignments), `names` (a CSV cell resolved
to a frame key), `report` (problem lines and the summary table), and the browser labeller: `payloads` (its JSON, the
request a pydantic model) and `server` with `static/` (a standard-library HTTP server and its one page). The
`handover label` command itself is `stages/label.py`; nothing here imports it back."""

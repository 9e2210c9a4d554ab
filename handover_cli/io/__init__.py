"""File and folder plumbing, below every stage: `store` (atomic writes, validated loads whose errors name the file
and field, sha256, the OS lock of a store, the append-only sidecar that makes long stages resumable), `frame_sources`
(where frames come from — sliced folders, plain folders, image files, videos — planned and read in order),
`images` (robust decoding of one image file to RGB), `ahead` (the bounded thread read-ahead frames are decoded
with) and `video` (the one place videos are opened, and the `--every`/`--fps`/`--start`/`--end` frame choice).
Nothing here knows about models or labels."""

site_name: handover
site_description: Recognise when a person offers an object to a robot, from RGB frames (Kwan, Tan & Cosgun).
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
extra_css:
  - stylesheets/extra.css
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ['.']
      check_paths: true
nav:
  - Home: index.md
  - Install: install.md
  - Quick tour: tour.md
  - Guide:
      - Slicing videos: slicing.md
      - Perception and weights: perception.md
      - Labelling: labelling.md
      - Training and evaluation: training.md
      - Baselines: baselines.md
      - Reproducing the paper: paper.md
      - Deployment: deployment.md
      - Live camera: live.md
      - Running on a cluster: cluster.md
      - Datasets: datasets.md
      - Python API: api.md
      - Extending: extending.md
  - Reliability: reliability.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
  - Reference:
      - CLI reference: reference/cli.md
      - Artifact reference: reference/artifacts.md

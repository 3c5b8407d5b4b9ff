site_name: graphslam
site_description: Factor-graph smoothing for underwater navigation with forward-looking sonar, ray-traced acoustics and EOF sound speed estimation
docs_dir: docs
site_dir: out/site
strict: true
use_directory_urls: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

hooks:
  - mkdocs_hooks.py

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: false
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The estimators: methods.md
      - Configuration: configuration.md
      - What a run writes: outputs.md
      - Studies: studies.md
      - Importing recorded data: import.md
      - Acoustics: acoustics.md
      - Scenarios: scenarios.md
      - SSP epochs and EOF crossing: eof_crossing.md
      - The chart: chart.md
      - Faults and bad input: faults.md
      - Journal and recovery: journal.md
      - Accuracy: accuracy.md
      - Performance: performance.md
      - Architecture: architecture.md
      - Development: development.md
  - Notebooks:
      - notebooks.md
      - notebooks/01_ray_tracing_mismatch.ipynb
      - notebooks/02_navigation_correction.ipynb
      - notebooks/03_eof_estimation.ipynb
      - notebooks/04_imm_manoeuvre.ipynb
      - notebooks/05_fastslam_revisits.ipynb
      - notebooks/06_monte_carlo_comparison.ipynb
  - Reference:
      - Command line: cli.md
      - Mission log format: mission_log.md
      - API:
          - Acoustics: api/acoustics.md
          - Mission log: api/missionlog.md
          - Backend: api/backend.md
          - Baselines: api/baselines.md
          - Studies: api/studies.md
          - Factors: api/factors.md
          - Scenarios: api/scenarios.md

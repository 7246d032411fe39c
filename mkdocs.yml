# The manual: `mkdocs build --strict` (run by tests/test_docs.py; `make docs` builds site/).
site_name: mcstudy
site_description: Monte Carlo reliability and observability analysis of platform INS calibration on a stationary base
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false   # the built site opens from disk, like the report

theme:
  name: material
  font: false               # no web fonts: the site needs no network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:        # examples/ scripts included verbatim in docs/examples.md
      base_path: [.]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 4
            filters: ["!^_"]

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

nav:
  - Getting started: index.md
  - Examples: examples.md
  - Command line: cli.md
  - Scenario files: scenario.md
  - The report: report.md
  - Reliability: reliability.md
  - Guides:
      - Covariance analysis: guide/analyze.md
      - Monte Carlo consistency: guide/montecarlo.md
      - Observability: guide/observability.md
      - Flight: guide/flight.md
      - Sweeps: guide/sweep.md
      - Program design: guide/design.md
      - Closed-loop calibration: guide/schemes.md
      - Model mismatch: guide/mismatch.md
      - Records: guide/records.md
      - Input ranges and limits: guide/input-ranges.md
  - Theory:
      - Frames and conventions: theory/frames.md
      - The model: theory/model.md
      - Numerics: theory/numerics.md
      - Estimators: theory/estimators.md
      - Statistics: theory/statistics.md
      - Verdicts, rates and power: theory/verdicts.md
      - The equality contract: theory/equality.md
  - Reading of the paper: paper.md
  - Developers:
      - The developers' guide: developer.md
      - Adding a report section: developer/add-section.md
      - Adding a mismatch source: developer/add-source.md
      - Adding an estimator: developer/add-estimator.md
  - API reference: api.md

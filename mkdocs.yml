# The manual: `make docs` builds it with --strict into site/ (a broken link or reference fails).
site_name: dynocc
site_description: Dynamics-aware occupancy prediction around an autonomous vehicle
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default
    primary: indigo

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            # parameters documented by shape and unit in prose, not by type: no warnings
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 3

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Usage: usage.md
  - Configuration: configuration.md
  - The pipeline: pipeline.md
  - Data:
      - Datasets: datasets.md
      - Your own data: own-data.md
      - Dataset formats: formats.md
  - Extending: extending.md
  - Online use: online.md
  - When things go wrong: troubleshooting.md
  - Benchmarks: benchmarks.md
  - Background:
      - The method: method.md
      - Networks: baselines.md
  - API reference: api.md
  - Reports and changes: reports.md

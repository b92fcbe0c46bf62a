# `make docs` builds this site into site/ with `mkdocs build --strict`: a broken link, a missing
# page or an unresolved reference fails the build. The reference pages are generated from the
# code by the hook below at every build.
site_name: doraemon-replay
site_description: Record, replay, evaluate and view the DORAEMON navigation agent.
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
  screenshots/node_modules/
hooks:
  - docs/hooks/reference.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - pymdownx.details
  - pymdownx.superfences
  - tables
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            heading_level: 3
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn
nav:
  - Home: index.md
  - Guides:
      - Recording: guides/recording.md
      - Replay and goldens in CI: guides/replay-ci.md
      - Offline analysis: guides/analysis.md
      - The HTML report: guides/report.md
      - GOAT: guides/goat.md
      - Real robots: guides/robots.md
      - Clusters: guides/clusters.md
      - The stand-in VLM: guides/standin.md
      - Viewing: guides/viewing.md
  - Reference:
      - reference/index.md
      - CLI: reference/cli.md
      - Configuration: reference/config.md
      - Log format: reference/log-format.md
      - Exit codes: reference/exit-codes.md
      - Python API: reference/api.md
      - Log format guide: log-format.md
      - Configuration ranges: config-ranges.md
  - Explanations:
      - The agent against the paper: explanations/agent.md
      - What the toolkit measures: explanations/measures.md
      - Determinism and portability: explanations/determinism.md
      - Performance: performance.md
      - Development: development.md

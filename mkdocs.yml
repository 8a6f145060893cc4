# The documentation site: `mkdocs build --strict` (tests/test_docs.py runs it), `mkdocs serve` to
# read it locally. Pages are Markdown under docs/; the API reference is read from the docstrings.
site_name: symoden-bench
site_description: Symplectic ODE-Net and its baselines on MuJoCo ground truth, with control
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default

# The committed results stores are data, not pages: their run folders (models, checkpoints,
# histories, videos) would only bloat the site. Their README and reports stay.
exclude_docs: |
  results/**/*.pt
  results/**/*.json
  results/**/*.csv
  results/**/*.npz
  results/**/*.py
  results/**/*.txt
  results/**/*.html

# Pages built but left out of the navigation without a warning: the stores' reports (reached
# from the results page).
not_in_nav: |
  results/**/*.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are prose with code in backticks, not Google or NumPy sections:
            # render them as Markdown, parse nothing out of them.
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: false
            members_order: source
            heading_level: 2
            filters: ["!^_"]

nav:
  - Home: index.md
  - Architecture: architecture.md
  - Tasks and conventions: tasks.md
  - Runner and store: runner.md
  - Reliability: reliability.md
  - Models and training: models.md
  - Benchmark your own model: own-model.md
  - Metrics: metrics.md
  - Control and video: control.md
  - Speed: speed.md
  - What the tests prove: tests.md
  - The paper: paper.md
  - Results: results/README.md
  - Benchmark files: benchmarks/README.md
  - API reference:
      - Systems, tasks, data: api/data.md
      - Models: api/models.md
      - Training, metrics, scoring: api/train.md
      - Control and rendering: api/control.md
      - Environments and the control benchmark: api/envs.md
      - Sweeps, runner, report: api/runner.md

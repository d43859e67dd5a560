# The documentation site: `mkdocs serve` to read it, `mkdocs build --strict` to check it
# (tests/test_docs.py runs the strict build, so a broken link or reference fails the tests).
# Install with `pip install -e ".[docs]"` (the test extra has the same packages).
site_name: vprsearch
site_description: Hyperparameter search for binary visual place recognition models, with an honest comparison of optimizers.
docs_dir: docs
strict: true
exclude_docs: hooks/
hooks:
  - docs/hooks/rst_roles.py # the docstrings' :class:`X` roles shown as code

theme:
  name: material
  font: false # no Google Fonts: the site reads offline
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/weather-night, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/weather-sunny, name: Light mode}

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            # the docstrings are reStructuredText-flavoured prose (``code``, :class:`X`), not
            # Google or NumPy sections: render them as text, do not parse sections
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Commands and run options: guide/cli.md
      - Search spaces: guide/search-spaces.md
      - Optimizers: guide/optimizers.md
      - "ROA: budgets, resume and mode: adaptive": optimizers/roa.md
      - The run folder: guide/run-folder.md
      - Resume, the lock and faults: guide/runs.md
      - Watching a run: guide/watching.md
      - Limits and checks: guide/limits.md
      - The HTML report and trials table: guide/report.md
      - Parallel trials, clusters and GPUs: guide/parallel.md
      - Multi-fidelity: guide/fidelity.md
      - Compare and replay: guide/compare.md
      - Export and evaluate: guide/export.md
      - Models and metrics: guide/models.md
      - Data: guide/data.md
      - Integrations (Optuna, Ray Tune, MLflow): guide/integrations.md
  - Benchmarks:
      - Overview: benchmarks/index.md
      - The main job: benchmarks/main-job.md
      - Which optimizer wins (replay tables): benchmarks/replay-tables.md
      - Surrogate benchmark (continuous): benchmarks/surrogate.md
      - Optimizers on benchmark functions: benchmarks/functions.md
      - Models: benchmarks/models.md
      - Data: benchmarks/data.md
      - Nordland: benchmarks/nordland.md
      - Objective noise: benchmarks/objective-noise.md
      - Two-stage and distillation: benchmarks/recipe.md
      - Driver and executors: benchmarks/driver.md
  - API reference:
      - vprsearch: reference/vprsearch.md
      - vprsearch.optimizers: reference/optimizers.md
      - vprsearch.study: reference/study.md
      - vprsearch.journal: reference/journal.md
  - Development: development.md
  - Architecture: architecture.md

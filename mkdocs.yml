# The documentation site: `pip install -e ".[docs]" && mkdocs build --strict`
# (CI builds it so: .ci/run); `mkdocs serve` to browse it while writing.
site_name: tiheap
site_description: A simulator of vertically shaken thin granular layers on Taichi
docs_dir: docs
site_dir: site
repo_url: null
theme:
  name: readthedocs
  navigation_depth: 3
strict: true
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  *.npz
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
nav:
  - Home: index.md
  - User guide:
      - Running: guide/running.md
      - Outputs: guide/outputs.md
      - Checkpoints and restarts: guide/checkpoints.md
      - Sweeps and the store: guide/sweeps.md
      - The six questions: guide/questions.md
      - Readings and calibration: guide/readings.md
      - GPU: guide/gpu.md
      - What is reproducible: guide/reproducibility.md
      - Python API: guide/python.md
      - Scripts: guide/scripts.md
  - Examples:
      - An ensemble into xarray: examples/ensemble.md
      - A custom observer: examples/observer.md
  - The model: model.md
  - Analysis:
      - Definitions of the fits: analysis.md
      - Coarsening observables: coarsening.md
  - Results:
      - The six answers: results/answers.md
      - The report (questions 1, 2, 6): results/answers/report.md
      - The earlier avalanche's report: results/answers/pre26/report.md
      - The answers over the readings: results/map/README.md
      - The map's table: results/map/map.md
      - The baselines' offset: results/offset/README.md
      - The offset's scripts: results/offset/scripts/README.md
  - Performance: performance.md
  - Start-up of the default run: startup.md
  - API reference: api.md
  - Development:
      - How tiheap is built: architecture.md
      - Contributing: contributing.md

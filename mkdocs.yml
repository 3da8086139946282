site_name: prioctl
site_description: Learning prioritized control laws over motor primitives (after Kober & Peters, IROS 2012)
repo_name: prioctl
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    primary: indigo
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            heading_level: 3
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: [!relative $config_dir]
      check_paths: true
  - mkdocs-click
watch:
  - CHANGELOG.md
exclude_docs: |
  examples/*.py
  hooks.py
  make_gif.sh
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Concepts: concepts.md
  - Formulation and choices: formulation.md
  - Worked examples:
      - examples/index.md
      - Record, fit, evaluate: examples/record_fit_eval.md
      - A law in your own 500 Hz loop: examples/control_loop.md
      - Your own robot: examples/own_robot.md
      - Linear against kernel: examples/linear_vs_kernel.md
      - Exhaustive against greedy search: examples/search.md
      - A real robot's logs: examples/import_log.md
  - Ordering search and Table I: search.md
  - A task for the kernel law: kernel_task.md
  - How prioctl decides: decides.md
  - The study behind the defaults: study.md
  - The real-robot level: real_robot.md
  - Pictures of episodes: render.md
  - Evaluation on a cluster: cluster.md
  - File formats: formats.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
  - Reference:
      - CLI: cli.md
      - Python API: api.md

# The documentation site: `make docs` builds it into site/ (mkdocs-material, API reference by
# mkdocstrings from the docstrings). The tutorials' code is run by tests/test_tutorials.py.
site_name: stickjax
site_description: A differentiable JAX simulator of the stick insect's middle leg (Knops et al. 2013), built to fit recorded data
repo_name: stickjax
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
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
            members_order: source
            show_root_heading: true
            heading_level: 2
nav:
  - Home: index.md
  - Targets: targets.md
  - Tutorials:
      - Simulate the FE system and the leg: tutorials/simulate.md
      - Fit and predict a held-out trial-leg: tutorials/fit.md
      - A parameter sweep: tutorials/sweep.md
  - The model: model.md
  - Fitting: fitting.md
  - The six-legged replay: replay.md
  - How a run is integrated: solvers.md
  - API reference: api.md

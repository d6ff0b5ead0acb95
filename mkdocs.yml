site_name: rzeppa_jax
site_description: How tight must each tolerance of a Rzeppa joint be? A differentiable multibody model in JAX.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - One joint: tutorials/one-joint.md
      - The paper's study: tutorials/paper-study.md
      - Which tolerance matters: tutorials/which-tolerance.md
      - A production population: tutorials/population.md
      - Tolerances for a drawing: tutorials/allocation.md
      - The clearance model: tutorials/clearance.md
  - How-to and reference:
      - Commands and their output: guides/commands.md
      - Configuration reference: configuration.md
      - The quasi-static path: guides/quasistatic.md
      - Sensitivities: guides/sensitivity.md
      - Monte Carlo: guides/montecarlo.md
      - Several processes and machines: guides/processes.md
      - Allocation: guides/allocation.md
      - Contact with clearance: guides/clearance.md
      - Compile time and the cache: guides/compile-cache.md
  - The model: model.md
  - Validation: validation.md
  - Performance: performance.md
  - API: api.md
  - Architecture: ARCHITECTURE.md
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: [docs/generated, .]
      check_paths: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  hooks.py
  tutorials/run.py
  generated/**/*.md
  generated/**/*.npz
  generated/**/checkpoint/
  generated/**/chunks/

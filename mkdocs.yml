# The manual: `pip install -c .ci/constraints.txt -e '.[docs]' && mkdocs build --strict`
# (.ci/run builds it so after the tests; a warning is an error).
site_name: cstr-cosim
site_description: An exact feedback-linearization controller for an isothermal CSTR as FMI 2.0 and 3.0 co-simulation FMUs, and a generic co-simulation master
strict: true
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - toc.follow
nav:
  - Home: index.md
  - The FMUs: fmus.md
  - Other tools: hosts.md
  - The master (cosim): master.md
  - The application (cstr-cosim): application.md
  - Performance: performance.md
  - API reference: api.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

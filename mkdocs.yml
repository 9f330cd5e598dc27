# The API reference, generated from the docstrings: `make docs` (mkdocs build --strict, in
# CI), or `.venv/bin/mkdocs serve` to browse it. mkdocstrings reads the source statically
# (griffe): the reference builds without PyTorch, gRPC or any other extra imported.
site_name: robolethe
site_description: An episodic long-term memory for robots that forgets on purpose
docs_dir: docs
site_dir: site
strict: true
# the griffe extension below is code, not a page
exclude_docs: |
  *.py
nav:
  - Home: index.md
  - API reference:
      - Memory and queries: api/memory.md
      - Policies: api/policy.md
      - Sleep: api/sleep.md
      - Over the network: api/network.md
      - Fleet: api/fleet.md
      - Recorder: api/recorder.md
      - Errors and extras: api/errors.md
  - Architecture: ARCHITECTURE.md
  - Results: results.md
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  # every page and link is checked; a broken one fails --strict
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/griffe_rst.py:ReSTRoles
            docstring_style: google
            # public names only: nothing that starts with an underscore
            filters: ["!^_"]
            members_order: source
            merge_init_into_class: true
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            show_symbol_type_heading: true
            show_if_no_docstring: false
            inherited_members: false
            heading_level: 2

# The documentation site: mkdocs build --strict -f docs/mkdocs.yml (pip install -e ".[docs]").
# The pages are plain Markdown that also reads on a code host; this file lives beside them.
site_name: evtjax
site_description: How often the Extended Voting Theorems and the modified ZMTEP hold
docs_dir: .
site_dir: ../site
exclude_docs: |
  mkdocs.yml
theme:
  name: material
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Your own objects: objects.md
  - Concepts and glossary: concepts.md
  - Theory as implemented: theory.md
  - Commands: commands.md
  - Studies: studies.md
  - Study fields: studies-fields.md
  - Physics: physics.md
  - Results: results.md
  - Validation on real pushes: validation.md
  - Speed: speed.md
  - Development: development.md
  - API: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [..]
          options:
            show_source: false
            docstring_style: google
markdown_extensions:
  - tables
  - toc:
      permalink: true

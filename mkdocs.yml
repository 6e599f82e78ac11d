# The docs site: `make docs` (mkdocs build --strict) writes it to site/; `mkdocs serve` while editing.
# tests/test_docs_site.py builds it too: a broken link or anchor, or a page left out of the nav, fails it.
site_name: plc-ctrl
site_description: Control software for Programmable Locking Cell robots — the daemon plcd, the plc client, the simulator, the models
docs_dir: docs
site_dir: site
use_directory_urls: false   # site/ opens from the disk: page.html, not page/index.html
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

# every warning below fails a --strict build
validation:
  nav:
    omitted_files: warn     # a page in docs/ that the nav leaves out
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - attr_list
  - admonition
  - pymdownx.highlight
  - pymdownx.superfences:
      custom_fences:
        # docs/state_machine.md's diagrams (tools/gen_docs.py writes them as ```mermaid blocks)
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

nav:
  - Home: index.md
  - Using it:
      - Running plcd: running.md
      - Task files: tasks.md
      - Stiffness, loads and overload: stiffness.md
      - Robot configs: configs.md
      - Simulator, faults and scenarios: simulator.md
  - Developing:
      - Testing: testing.md
      - Performance: performance.md
  - How it is built:
      - What is built, and where: layout.md
      - Architecture: architecture.md
      - Models: models.md
      - CAN protocol: protocol.md
      - State machines: state_machine.md

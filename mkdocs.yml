site_name: explore-viz
site_description: Decentralized multi-agent exploration where communicating is an action
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true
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
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tour: tour.md
  - Commands: cli.md
  - Environment:
      - Model decisions: environment.md
      - Design contract: design.md
      - Maps and policies: maps-and-policies.md
  - Learning:
      - Networks, training, evaluation: learning.md
      - Results: results.md
      - One policy for every team: general-policy.md
      - Fair comparisons: fair-comparisons.md
      - Sweeps and clusters: sweeps.md
  - The app:
      - Controls, lab bench, editing: app.md
      - App settings: app-settings.md
  - TurtleBot3:
      - World and Table 6: turtlebot.md
      - Localization: localization.md
  - Recordings: recordings.md
  - Benchmarks: benchmarks.md
  - Bad input:
      - Bad input: bad-input.md
      - Bad input, second round: faults.md
  - Python API: api.md
  - Changelog: changelog.md

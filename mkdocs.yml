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
  - Guide:
      - Using it from Python: guide/python.md
      - The command line: guide/commands.md
      - Real recordings: guide/real_bags.md
      - Streams and their fields: guide/streams.md
      - On the robot: guide/on_the_robot.md
      - Policies: guide/policies.md
      - Budgets: guide/budgets.md
      - Storage tiers: guide/tiers.md
      - Sightings: guide/sightings.md
      - Viewer: guide/viewer.md
      - Fleet: guide/fleet.md
      - Reliability: guide/reliability.md
      - Simulated episodes: guide/simulator.md
  - API reference:
      - Memory and queries: api/memory.md
      - Policies: api/policy.md
      - Sleep: api/sleep.md
      - Over the network: api/network.md
      - Fleet: api/fleet.md
      - Recorder: api/recorder.md
      - Errors and extras: api/errors.md
  - Architecture: ARCHITECTURE.md
  - Internals: internals.md
  - Results: results.md
  - Decisions:
      - Index: decisions/README.md
      - 001 PNG online, WebP at sleep: decisions/001_png_online_webp_at_sleep.md
      - 002 Reading the equations: decisions/002_reading_the_papers_equations.md
      - 003 Online filters in C: decisions/003_online_filters_in_c.md
      - 004 Verdicts on arrival: decisions/004_verdicts_on_arrival.md
      - 005 The offline pipeline: decisions/005_offline_pass_pipeline.md
      - 006 Robot-state thresholds: decisions/006_robot_state_thresholds.md
      - 007 Consolidation batches: decisions/007_consolidation_batching_and_priority.md
      - 008 The eviction value: decisions/008_eviction_value.md
      - 009 A cap per entity: decisions/009_one_cap_per_entity.md
      - 010 Share or cap: decisions/010_share_versus_cap.md
      - 011 Lossless WebP tiers: decisions/011_tiers_lossless_webp_only.md
      - 012 The packed ledger: decisions/012_packed_ledger.md
      - 013 Small pages: decisions/013_small_pages_at_reclaim.md
      - 014 Sightings: decisions/014_sightings_from_the_robot.md
      - 015 Queries over time: decisions/015_judging_by_queries_over_time.md
      - 016 The fleet: decisions/016_fleet_on_lance_and_ray.md
      - 017 Gap and burst ceiling: decisions/017_online_budget_gap_and_burst_ceiling.md
      - 018 DDS buffers for frames: decisions/018_dds_buffers_for_camera_frames.md
      - 019 Stream fields and ros: decisions/019_streams_fields_and_the_ros_field.md
      - 020 Coverage and a flat age: decisions/020_coverage_and_flat_age_for_the_whole_life.md
      - 021 Recorder memory and wakeups: decisions/021_recorder_memory_and_wakeups.md
      - 022 Evicting by what a frame last shows: decisions/022_evicting_by_what_a_frame_last_shows.md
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

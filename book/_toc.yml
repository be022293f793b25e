# Pages in the paper's order (DESIGN section 1). executed/ holds the notebooks run by papermill.
format: jb-book
root: intro
parts:
  - caption: The verdict
    chapters:
      - file: claims
  - caption: Theory
    chapters:
      - file: executed/00_pullback_geometry
      - file: executed/00b_identities
  - caption: The augmented pendulum
    chapters:
      - file: executed/01_augmented_pendulum
      - file: executed/02_learning
      - file: executed/02b_orthogonality
      - file: executed/03_regulation
      - file: executed/04_tracking
      - file: executed/05_iss
  - caption: The underactuated puppet
    chapters:
      - file: executed/06_puppet
  - caption: Your own system
    chapters:
      - file: executed/07_your_own_system
  - caption: Engineering
    chapters:
      - file: performance
      - file: reproducibility
      - file: execution
      - file: paper_map
      - file: api
      - file: figures
      - file: bibliography

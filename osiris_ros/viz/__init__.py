"""What a person looks at: the bird's-eye picture, the rerun recording, the RViz set-up of a run."""

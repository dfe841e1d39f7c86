"""Where outputs live: atomic local files and staged output folders (`files`), and local or object-store
locations (`location`)."""

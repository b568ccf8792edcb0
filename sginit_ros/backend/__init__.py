"""The backend: dense bundle adjustment, the update operator, the mapper (window rounds), scale
handling and the final global BA."""

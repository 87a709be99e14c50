"""Bond graphs: model loading, validation, causality and symbolic equations."""

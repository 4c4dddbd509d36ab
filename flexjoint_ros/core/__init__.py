"""The numeric core: model, controller, plant, filters, command, simulations. numpy/scipy only."""

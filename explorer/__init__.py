"""The explorer: a viser web app that shows a ColonSLAM map in the browser."""

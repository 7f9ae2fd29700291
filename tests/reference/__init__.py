"""The numpy forms of the controller's equations: what the compiled kernels are checked against
(as filterpy keeps the textbook forms of its filters). Not used by the product."""

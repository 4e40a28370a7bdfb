/* Symbol prefix of the csqp runtime (sqp, ocp_qp, dense): included first by each of their headers.
 *
 * This copy renames nothing: the runtime compiled on its own, as csqp's tests do. A generated
 * solver's directory has its own copy (codegen/generate.py, write_prefix_header) that renames
 * every external runtime symbol csqp_X to NAME_csqp_X, so that several generated solvers (two
 * robots, two horizons) link into one program, each with its own runtime. */
#ifndef CSQP_PREFIX_H
#define CSQP_PREFIX_H
#endif

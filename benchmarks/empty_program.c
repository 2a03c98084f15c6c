/* SPDX-License-Identifier: Apache-2.0 */
/* The baseline of whole_process_benchmark: a C program that does nothing. */
int main(void) { return 0; }

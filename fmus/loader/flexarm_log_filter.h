/*
 * flexarm_log_filter.h - the host's logging choice, kept by both loaders (flexarm_loader.c for FMI 2.0,
 * flexarm_loader3.c for FMI 3.0): the inner binary always logs, and the loader passes on a message of
 * status below warning only when the host turned logging on (fmi2SetDebugLogging / fmi3SetDebugLogging)
 * and, if it named categories, for one of them ("logAll": every category).
 */
#ifndef FLEXARM_LOG_FILTER_H
#define FLEXARM_LOG_FILTER_H

#include <stdlib.h>
#include <string.h>

typedef struct {
    int logging_on;
    size_t n_categories;
    char **categories;
} flexarm_log_filter;

static void flexarm_log_filter_clear(flexarm_log_filter *filter) {
    for (size_t i = 0; i < filter->n_categories; i++) free(filter->categories[i]);
    free(filter->categories);
    filter->categories = NULL;
    filter->n_categories = 0;
}

/* The host's choice of a SetDebugLogging call; 0 when out of memory (the filter then keeps the
 * categories copied so far). */
static int flexarm_log_filter_set(flexarm_log_filter *filter, int logging_on, size_t n_categories,
                                  const char *const categories[]) {
    flexarm_log_filter_clear(filter);
    filter->logging_on = logging_on;
    if (n_categories == 0 || !categories) return 1;
    filter->categories = calloc(n_categories, sizeof *filter->categories);
    if (!filter->categories) return 0;
    for (size_t i = 0; i < n_categories; i++) {
        filter->categories[i] = strdup(categories[i] ? categories[i] : "");
        if (!filter->categories[i]) return 0;
        filter->n_categories = i + 1;
    }
    return 1;
}

/* Whether a message of `category` below warning status goes to the host. */
static int flexarm_log_filter_passes(const flexarm_log_filter *filter, const char *category) {
    if (!filter->logging_on) return 0;
    if (filter->n_categories == 0) return 1;
    for (size_t i = 0; i < filter->n_categories; i++) {
        if (strcmp(filter->categories[i], "logAll") == 0) return 1;
        if (category && strcmp(filter->categories[i], category) == 0) return 1;
    }
    return 0;
}

#endif

/*
 * flexarm_python.h - what an FMU's loader needs before it can load pythonfmu's (or pythonfmu3's)
 * binary, which leaves the Python C-API symbols unresolved: Python in the process, and the binary
 * beside the loader. Static functions, for the loader that includes this header.
 *
 *  - flexarm_provide_python: if the process has no Python (no Py_IsInitialized symbol), load
 *    libpython with RTLD_GLOBAL from $FLEXARM_LIBPYTHON, else from LIBPYTHON in
 *    <resources>/flexarm_python.txt (written at build time); PYTHONHOME and PYTHONPATH from that
 *    file are set only where the environment leaves them unset;
 *  - flexarm_open_beside: dlopen a library in the directory of the library holding `self`.
 */
#ifndef FLEXARM_PYTHON_H
#define FLEXARM_PYTHON_H

#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FLEXARM_PYTHON_SETTINGS "flexarm_python.txt"

/* Value of `key` in the KEY=VALUE file <resources>/flexarm_python.txt, copied into `value`; 0 if absent. */
static int flexarm_python_setting(const char *resources, const char *key, char *value, size_t size) {
    char file[4096], line[8192];
    snprintf(file, sizeof file, "%s/%s", resources, FLEXARM_PYTHON_SETTINGS);
    FILE *f = fopen(file, "r");
    if (!f) return 0;
    int found = 0;
    const size_t key_length = strlen(key);
    while (!found && fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (strncmp(line, key, key_length) == 0 && line[key_length] == '=' && line[key_length + 1]) {
            snprintf(value, size, "%s", line + key_length + 1);
            found = 1;
        }
    }
    fclose(f);
    return found;
}

/* Makes the Python C API available to the binary (see the header comment); an error text or NULL. */
static const char *flexarm_provide_python(const char *resources, char *error, size_t size) {
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized")) return NULL;
    char value[8192];
    const char *names[] = {"PYTHONHOME", "PYTHONPATH"};
    for (int i = 0; i < 2; i++)
        if (!getenv(names[i]) && flexarm_python_setting(resources, names[i], value, sizeof value))
            setenv(names[i], value, 0);
    const char *library = getenv("FLEXARM_LIBPYTHON");
    if (!library || !*library) {
        if (!flexarm_python_setting(resources, "LIBPYTHON", value, sizeof value)) {
            snprintf(error, size, "no Python in this process and no LIBPYTHON in %s/%s; set FLEXARM_LIBPYTHON "
                     "to the path of a shared libpython", resources, FLEXARM_PYTHON_SETTINGS);
            return error;
        }
        library = value;
    }
    if (!dlopen(library, RTLD_NOW | RTLD_GLOBAL)) {
        snprintf(error, size, "cannot load libpython (%s); set FLEXARM_LIBPYTHON to a shared libpython", dlerror());
        return error;
    }
    return NULL;
}

/* dlopen(RTLD_NOW | RTLD_LOCAL) of `name` in the directory of the library that holds `self`; NULL
 * with the reason in `error`. `path` receives the library's own path (for RTLD_NODELETE). */
static void *flexarm_open_beside(const void *self, const char *name, char *own_path, size_t own_size,
                                 char *error, size_t size) {
    Dl_info info;
    char path[4096];
    if (!dladdr(self, &info) || !info.dli_fname) {
        snprintf(error, size, "cannot locate the FMU's binary directory");
        return NULL;
    }
    snprintf(own_path, own_size, "%s", info.dli_fname);
    const char *slash = strrchr(info.dli_fname, '/');
    const int directory_length = slash ? (int)(slash - info.dli_fname) : 1;
    snprintf(path, sizeof path, "%.*s/%s", directory_length, slash ? info.dli_fname : ".", name);
    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!handle) snprintf(error, size, "cannot load %s: %s", path, dlerror());
    return handle;
}

#endif

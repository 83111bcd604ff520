// The create-mission form in the document: built from the form's description
// (mission_form.js), read back as strings, and marked where a value is wrong. The
// rules of the form live in mission_form.js; this module only renders them.

import { FIELD_GROUPS, controlId, defaultValues, fieldId, fieldVisible } from "./mission_form.js";

const $ = (id) => document.getElementById(id);

export function renderCreateForm() {
  const container = $("create-fields");
  container.replaceChildren();
  for (const group of FIELD_GROUPS) {
    const fieldset = document.createElement(group.collapsed ? "details" : "fieldset");
    fieldset.dataset.group = group.key;
    if (group.variants) fieldset.dataset.variants = group.variants.join(" ");
    if (group.algorithms) fieldset.dataset.algorithms = group.algorithms.join(" ");
    const legend = document.createElement(group.collapsed ? "summary" : "legend");
    legend.textContent = group.legend;
    fieldset.append(legend);
    for (const field of group.fields) {
      const id = fieldId(group, field);
      const row = document.createElement("div");
      row.className = "field-row";
      row.dataset.fieldId = id;
      const label = document.createElement("label");
      label.htmlFor = id;
      label.textContent = field.label;
      let control;
      if (field.kind === "select") {
        control = document.createElement("select");
        for (const option of field.options) {
          const element = document.createElement("option");
          element.value = option;
          element.textContent = option === "" ? "(default)" : option;
          control.append(element);
        }
      } else if (field.kind === "list" && field.name === "prior") {
        control = document.createElement("textarea");
        control.rows = 2;
      } else {
        control = document.createElement("input");
        control.type = "text";
        control.inputMode = field.kind === "int" || field.kind === "float" ? "decimal" : "text";
        control.autocomplete = "off";
        if (field.kind === "text") control.spellcheck = false;
        if (field.optional) control.placeholder = "default";
      }
      control.id = id;
      control.name = id;
      row.append(label, control);
      if (field.suggest) {
        // Values to pick from, filled later (setSuggestions); typing another stays possible.
        const list = document.createElement("datalist");
        list.id = `${id}-options`;
        control.setAttribute("list", list.id);
        row.append(list);
      }
      const help = document.createElement("div");
      help.className = "field-help";
      help.id = `${id}-help`;
      help.textContent = field.help ?? "";
      help.hidden = !field.help;
      control.setAttribute("aria-describedby", help.id);
      row.append(help);
      fieldset.append(row);
    }
    container.append(fieldset);
  }
  fillForm(defaultValues());
}

export function fillForm(values) {
  for (const [id, value] of Object.entries(values)) {
    const control = $(id);
    if (control) control.value = value;
  }
  clearFormErrors();
  applyVisibility();
}

export function formValues() {
  const values = {};
  for (const group of FIELD_GROUPS) {
    for (const field of group.fields) {
      const id = fieldId(group, field);
      values[id] = $(id)?.value ?? "";
    }
  }
  return values;
}

/** Show the fields of the chosen model variant and planner algorithm, hide the others. */
export function applyVisibility() {
  const variant = $(controlId("model", "variant")).value;
  const algorithm = $(controlId("planner", "algorithm")).value;
  for (const group of FIELD_GROUPS) {
    const groupVisible = (!group.variants || group.variants.includes(variant)) &&
      (!group.algorithms || group.algorithms.includes(algorithm));
    for (const field of group.fields) {
      const row = document.querySelector(`[data-field-id="${fieldId(group, field)}"]`);
      if (row) row.hidden = !groupVisible || !fieldVisible(group, field, variant, algorithm);
    }
  }
  for (const fieldset of document.querySelectorAll("#create-fields [data-variants], #create-fields [data-algorithms]")) {
    const { variants, algorithms } = fieldset.dataset;
    fieldset.hidden = (variants !== undefined && !variants.split(" ").includes(variant)) ||
      (algorithms !== undefined && !algorithms.split(" ").includes(algorithm));
  }
}

/** Offer `values` in the list of the field `id` (one with `suggest`). */
export function setSuggestions(id, values) {
  const list = $(`${id}-options`);
  if (!list) return;
  list.replaceChildren(...values.map((value) => Object.assign(document.createElement("option"), { value })));
}

/** Replace the help under a field; shown after its error, if one is marked now. */
export function setFieldHelp(id, text) {
  const help = $(`${id}-help`);
  if (!help) return;
  if (help.dataset.original !== undefined) {
    help.dataset.original = text;
    return;
  }
  help.textContent = text;
  help.hidden = text === "";
}

export function clearFormErrors() {
  // The whole form's: the area's fields (area_form.js) are outside #create-fields.
  for (const control of document.querySelectorAll("#create-form [aria-invalid]")) {
    control.removeAttribute("aria-invalid");
  }
  for (const help of document.querySelectorAll("#create-form .field-help")) {
    const field = help.dataset.original;
    if (field !== undefined) {
      help.textContent = field;
      help.hidden = field === "";
      delete help.dataset.original;
      help.classList.remove("form-error");
    }
  }
  $("create-error").hidden = true;
}

export function markFieldError(id, message) {
  const control = $(id);
  const help = $(`${id}-help`);
  if (!control || !help) return;
  control.setAttribute("aria-invalid", "true");
  if (help.dataset.original === undefined) help.dataset.original = help.textContent;
  help.textContent = message;
  help.hidden = false;
  help.classList.add("form-error");
}

/** The form control a service error names (`model.n` -> f-model-n), if any. */
export function controlForField(field) {
  if (!field) return null;
  const [section, name] = String(field).split(/[.[]/);
  const id = `f-${section}-${name}`;
  return $(id) ? id : null;
}

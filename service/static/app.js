// FishDreamer demo page: choose a frame, POST it to /complete, render what comes back.
// Plain browser JavaScript with no dependencies, so the page works offline.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);

  const els = {
    form: $("complete-form"),
    file: $("image-file"),
    sample: $("sample-select"),
    selected: $("selected-source"),
    cx: $("fov-cx"),
    cy: $("fov-cy"),
    r: $("fov-r"),
    includeConfidence: $("include-confidence"),
    requireFov: $("require-fov"),
    sendTruth: $("send-truth"),
    button: $("complete-button"),
    status: $("status"),
    error: $("error"),
    warning: $("warning"),
    modelInfo: $("model-info"),
    results: $("results"),
    inputImage: $("input-image"),
    completedImage: $("completed-image"),
    overlayBase: $("overlay-base"),
    labelImage: $("label-image"),
    confidenceFigure: $("confidence-figure"),
    confidenceImage: $("confidence-image"),
    opacity: $("overlay-opacity"),
    opacityValue: $("overlay-opacity-value"),
    showFov: $("show-fov"),
    legendBody: document.querySelector("#legend tbody"),
    metrics: $("metrics"),
    apiKeyField: $("api-key-field"),
    apiKey: $("api-key"),
    downloadCompleted: $("download-completed"),
    downloadLabelColor: $("download-label-color"),
    downloadLabel: $("download-label"),
    downloadConfidence: $("download-confidence"),
  };
  // Void (trainId 255) is black in the Cityscapes palette, like a fisheye's dark border: the page shows it as a
  // white / grey checkerboard (neither grey is a class colour; magenta would be, nearly: sidewalk), so "no class"
  // cannot be mistaken for "untouched".
  const VOID_LEVELS = [255, 190];
  const VOID_CELL_PX = 8;
  const VOID_SWATCH = "repeating-conic-gradient(#ffffff 0 25%, #bebebe 0 50%) 0 0 / 0.6rem 0.6rem";
  const API_KEY_STORAGE = "fishdreamer-api-key";

  // The chosen frame: {kind: "file" | "sample", name, file?, url?, truthImageUrl?, truthLabelUrl?};
  // null until the user picks one.
  let source = null;
  let inputObjectUrl = null;
  // Class names and colours from GET /v1/model, keyed by class name.
  let classColors = new Map();
  let classOrder = [];

  // ---- messages ---------------------------------------------------------------------------

  function setStatus(text) {
    els.status.textContent = text;
  }

  function showError(text) {
    clearResults();
    els.error.textContent = text;
    els.error.hidden = false;
    setStatus("");
  }

  function clearError() {
    els.error.hidden = true;
    els.error.textContent = "";
  }

  function showWarning(text) {
    els.warning.textContent = text;
    els.warning.hidden = !text;
  }

  // After a failure nothing of the previous frame may stay on screen as if it were this one's result.
  function clearResults() {
    els.results.hidden = true;
    showWarning("");
    for (const img of [els.inputImage, els.completedImage, els.overlayBase, els.labelImage, els.confidenceImage]) {
      img.removeAttribute("src");
    }
    for (const link of [els.downloadCompleted, els.downloadLabelColor, els.downloadLabel, els.downloadConfidence]) {
      link.removeAttribute("href");
    }
    els.legendBody.replaceChildren();
    els.metrics.replaceChildren();
  }

  // ---- API key (only when the server is started with one) --------------------------------

  // Headers for the protected routes: the key the user entered, if any.
  function authHeaders(headers) {
    const key = els.apiKey.value.trim();
    return key ? { ...headers, "X-API-Key": key } : headers;
  }

  function askForApiKey() {
    els.apiKeyField.hidden = false;
  }

  // Turn a failed response into one sentence that says what happened and what to do.
  async function describeFailure(response) {
    let code = "";
    let detail = "";
    const body = await response.text();
    try {
      const parsed = JSON.parse(body);
      code = parsed.error || "";
      detail = typeof parsed.detail === "string" ? parsed.detail : JSON.stringify(parsed.detail ?? parsed);
    } catch (_) {
      detail = body.trim().slice(0, 300) || response.statusText;
    }
    const what = `HTTP ${response.status}${code ? `, ${code}` : ""}`;
    if (response.status === 401) {
      askForApiKey();
      const entered = els.apiKey.value.trim() !== "";
      return entered
        ? `The API key was refused (${what}). Check the key in the API key field and try again.`
        : `This server requires an API key (${what}). Enter it in the API key field and try again.`;
    }
    if (response.status === 429 || response.status === 503) {
      const retry = response.headers.get("Retry-After");
      const wait = retry ? ` Try again in ${retry} s.` : " Try again in a moment.";
      return `The service is busy (${what}): ${detail}.${wait}`;
    }
    if (response.status >= 400 && response.status < 500) {
      return `The service could not use this input (${what}): ${detail}`;
    }
    return `The service failed (${what}): ${detail}`;
  }

  // ---- model information and samples -----------------------------------------------------

  function paletteColor(entry) {
    if (Array.isArray(entry) && entry.length >= 3) return `rgb(${entry[0]}, ${entry[1]}, ${entry[2]})`;
    if (typeof entry === "string") return entry;
    return null;
  }

  // Accepts {classes: [name...], palette: [[r,g,b]...]} or {classes: [{name, color}...]}.
  function readClasses(info) {
    const classes = Array.isArray(info.classes) ? info.classes : info.class_names || [];
    const palette = Array.isArray(info.palette) ? info.palette : [];
    classColors = new Map();
    classOrder = [];
    classes.forEach((entry, index) => {
      const name = typeof entry === "string" ? entry : entry.name;
      if (!name) return;
      const color = paletteColor(typeof entry === "string" ? palette[index] : entry.color ?? palette[index]);
      classOrder.push(name);
      classColors.set(name, color);
    });
    classColors.set("void", VOID_SWATCH);
  }

  async function loadModelInfo() {
    try {
      const response = await fetch("/v1/model", { headers: authHeaders({ Accept: "application/json" }) });
      if (!response.ok) throw new Error(await describeFailure(response));
      const info = await response.json();
      readClasses(info);
      const parts = [
        info.variant && `model ${info.variant}`,
        info.input_size && `input ${info.input_size} px`,
        info.runtime && `runtime ${info.runtime}`,
        info.device && `device ${info.device}`,
        info.precision && `precision ${info.precision}`,
      ].filter(Boolean);
      els.modelInfo.textContent = parts.length ? `Serving ${parts.join(" · ")}.` : "Model information is available.";
    } catch (err) {
      els.modelInfo.textContent = `Model information is unavailable (${err.message}); the legend will show class names without colours.`;
    }
  }

  async function loadSamples() {
    try {
      const response = await fetch("/samples", { headers: { Accept: "application/json" } });
      if (!response.ok) throw new Error(await describeFailure(response));
      const samples = await response.json();
      els.sample.replaceChildren();
      const placeholder = new Option(samples.length ? "Choose a sample…" : "No samples bundled", "");
      els.sample.append(placeholder);
      for (const sample of samples) {
        const option = new Option(`${sample.name} (${sample.width}×${sample.height})`, sample.url);
        option.dataset.name = sample.name;
        if (sample.truth_image_url) option.dataset.truthImage = sample.truth_image_url;
        if (sample.truth_label_url) option.dataset.truthLabel = sample.truth_label_url;
        els.sample.append(option);
      }
    } catch (err) {
      els.sample.replaceChildren(new Option("Samples unavailable", ""));
      els.sample.disabled = true;
      showError(`Could not list the bundled samples: ${err.message}. You can still upload an image.`);
    }
  }

  // ---- choosing a frame -------------------------------------------------------------------

  function describeSource() {
    els.sendTruth.disabled = !(source && (source.truthImageUrl || source.truthLabelUrl));
    if (!source) {
      els.selected.textContent = "No frame chosen yet.";
    } else if (source.kind === "file") {
      els.selected.textContent = `Chosen: your file ${source.name} (${(source.file.size / 1024).toFixed(0)} KB).`;
    } else {
      els.selected.textContent = `Chosen: the sample ${source.name}.`;
    }
  }

  els.file.addEventListener("change", () => {
    clearError();
    const file = els.file.files && els.file.files[0];
    if (!file) {
      source = null;
    } else {
      source = { kind: "file", name: file.name, file };
      els.sample.value = "";
    }
    describeSource();
  });

  els.sample.addEventListener("change", () => {
    clearError();
    const option = els.sample.selectedOptions[0];
    if (!els.sample.value || !option) {
      source = null;
    } else {
      source = {
        kind: "sample",
        name: option.dataset.name || els.sample.value,
        url: els.sample.value,
        truthImageUrl: option.dataset.truthImage,
        truthLabelUrl: option.dataset.truthLabel,
      };
      els.file.value = "";
    }
    describeSource();
  });

  // ---- the request ------------------------------------------------------------------------

  // The FoV circle fields are all-or-nothing; returns null (use the default) or {cx, cy, r}.
  function readFovCircle() {
    const raw = { cx: els.cx.value.trim(), cy: els.cy.value.trim(), r: els.r.value.trim() };
    const given = Object.values(raw).filter((v) => v !== "").length;
    if (given === 0) return null;
    if (given < 3) throw new Error("Give the centre x, centre y and radius of the field-of-view circle together, or leave all three empty.");
    const circle = { cx: Number(raw.cx), cy: Number(raw.cy), r: Number(raw.r) };
    if (!Object.values(circle).every(Number.isFinite)) throw new Error("The field-of-view circle must be three numbers.");
    if (circle.r <= 0) throw new Error("The field-of-view radius must be greater than 0.");
    return circle;
  }

  async function fetchBlob(url, what) {
    let response;
    try {
      response = await fetch(url);
    } catch (err) {
      throw new Error(`Could not load ${what}: ${err.message}.`);
    }
    if (!response.ok) throw new Error(`Could not load ${what} (HTTP ${response.status}).`);
    return response.blob();
  }

  function sourceBlob() {
    if (source.kind === "file") return Promise.resolve(source.file);
    return fetchBlob(source.url, `the sample ${source.name}`);
  }

  // Ground truth goes with a bundled sample when asked for: the service then adds quality metrics.
  async function appendTruth(form) {
    if (source.kind !== "sample" || els.sendTruth.disabled || !els.sendTruth.checked) return;
    if (source.truthImageUrl) {
      form.append("gt_image", await fetchBlob(source.truthImageUrl, "the sample's ground-truth image"), "gt_image");
    }
    if (source.truthLabelUrl) {
      form.append("gt_label", await fetchBlob(source.truthLabelUrl, "the sample's ground-truth labels"), "gt_label.png");
    }
  }

  async function complete(event) {
    event.preventDefault();
    clearError();
    showWarning("");
    if (!source) {
      showError("Choose a frame first: upload an image or pick one of the bundled samples.");
      (els.file.disabled ? els.sample : els.file).focus();
      return;
    }
    let circle;
    try {
      circle = readFovCircle();
    } catch (err) {
      showError(err.message);
      els.cx.focus();
      return;
    }

    els.button.disabled = true;
    els.results.setAttribute("aria-busy", "true");
    setStatus(`Completing ${source.name}…`);
    const started = performance.now();
    try {
      const blob = await sourceBlob();
      const form = new FormData();
      form.append("image", blob, source.name);
      if (circle) {
        form.append("cx", String(circle.cx));
        form.append("cy", String(circle.cy));
        form.append("r", String(circle.r));
      }
      form.append("include_confidence", els.includeConfidence.checked ? "true" : "false");
      if (els.requireFov.checked) form.append("require_fov", "true"); // unchecked: the server's setting decides
      await appendTruth(form);

      let response;
      try {
        response = await fetch("/complete", {
          method: "POST",
          body: form,
          headers: authHeaders({ Accept: "application/json" }),
        });
      } catch (err) {
        throw new Error(`Could not reach the service (${err.message}). Is it still running?`);
      }
      if (!response.ok) throw new Error(await describeFailure(response));
      const result = await response.json();
      await render(result, blob);
      const roundTrip = performance.now() - started;
      const fallback = result.metrics && result.metrics.fov_source === "fallback";
      setStatus(
        `Done${fallback ? " (no fisheye border found)" : ""}: ${source.name} completed in ${roundTrip.toFixed(0)} ms (round trip).`,
      );
      showWarning(fallback ? FALLBACK_WARNING : "");
    } catch (err) {
      showError(err.message);
    } finally {
      els.button.disabled = false;
      els.results.removeAttribute("aria-busy");
    }
  }

  els.form.addEventListener("submit", complete);

  // ---- rendering --------------------------------------------------------------------------

  const FALLBACK_WARNING =
    "No fisheye border was found in this image (fov_source: fallback): the service assumed the largest circle " +
    "that fits and painted over everything outside it. For a plain photo that replaces real pixels; give the " +
    "field-of-view circle, or send require_fov=true to have such frames refused.";

  function pngDataUrl(base64, type = "png") {
    return `data:image/${type};base64,${base64}`;
  }

  // The colour segmentation with void pixels (pure black: no class has that colour) repainted as a checkerboard.
  async function voidShown(dataUrl) {
    const img = new Image();
    await setImage(img, dataUrl, "segmentation");
    const canvas = document.createElement("canvas");
    canvas.width = img.naturalWidth;
    canvas.height = img.naturalHeight;
    const context = canvas.getContext("2d");
    context.drawImage(img, 0, 0);
    const pixels = context.getImageData(0, 0, canvas.width, canvas.height);
    const data = pixels.data;
    for (let i = 0; i < data.length; i += 4) {
      if (data[i] === 0 && data[i + 1] === 0 && data[i + 2] === 0) {
        const x = (i / 4) % canvas.width;
        const y = Math.floor(i / 4 / canvas.width);
        const level = VOID_LEVELS[(Math.floor(x / VOID_CELL_PX) + Math.floor(y / VOID_CELL_PX)) % 2];
        data[i] = data[i + 1] = data[i + 2] = level;
      }
    }
    context.putImageData(pixels, 0, 0);
    return canvas.toDataURL("image/png");
  }

  function offerDownload(link, dataUrl, fileName) {
    if (dataUrl) {
      link.href = dataUrl;
      link.download = fileName;
      link.hidden = false;
    } else {
      link.removeAttribute("href");
      link.hidden = true;
    }
  }

  // Resolves once the image has decoded, so callers (and tests) see a rendered result.
  function setImage(img, src, what) {
    return new Promise((resolve, reject) => {
      img.onload = () => resolve();
      img.onerror = () => reject(new Error(`The ${what} could not be displayed by this browser.`));
      img.src = src;
    });
  }

  function drawFovCircles(result) {
    const circle = result.fov_circle || (result.metrics && result.metrics.fov_circle);
    for (const svg of document.querySelectorAll(".fov-overlay")) {
      svg.setAttribute("viewBox", `0 0 ${result.width} ${result.height}`);
      svg.setAttribute("preserveAspectRatio", "none");
      const shape = svg.querySelector("circle");
      if (circle) {
        shape.setAttribute("cx", circle.cx);
        shape.setAttribute("cy", circle.cy);
        shape.setAttribute("r", circle.r);
      }
      shape.style.display = circle ? "" : "none";
    }
  }

  function percent(fraction) {
    if (typeof fraction !== "number") return "—";
    return `${(fraction * 100).toFixed(fraction < 0.01 ? 2 : 1)} %`;
  }

  function renderLegend(classFractions) {
    const inFov = (classFractions && classFractions.in_fov) || {};
    const beyond = (classFractions && classFractions.beyond_fov) || {};
    const names = new Set([...classOrder, ...Object.keys(inFov), ...Object.keys(beyond)]);
    const rows = [...names]
      .map((name) => ({ name, inFov: inFov[name] ?? 0, beyond: beyond[name] ?? 0 }))
      .filter((row) => row.inFov >= 0.0005 || row.beyond >= 0.0005)
      .sort((a, b) => b.inFov + b.beyond - (a.inFov + a.beyond));
    els.legendBody.replaceChildren();
    for (const row of rows) {
      const tr = document.createElement("tr");
      const swatchCell = document.createElement("td");
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      const color = classColors.get(row.name);
      if (color) swatch.style.background = color;
      swatch.setAttribute("aria-hidden", "true");
      swatchCell.append(swatch);
      const nameCell = document.createElement("td");
      nameCell.textContent = row.name;
      const inCell = document.createElement("td");
      inCell.className = "num";
      inCell.textContent = percent(row.inFov);
      const beyondCell = document.createElement("td");
      beyondCell.className = "num";
      beyondCell.textContent = percent(row.beyond);
      tr.append(swatchCell, nameCell, inCell, beyondCell);
      els.legendBody.append(tr);
    }
  }

  function ms(value) {
    return typeof value === "number" ? `${value.toFixed(1)} ms` : "—";
  }

  // The service's conventions (model.metrics): PSNR in dB, SSIM in [0, 1], mIoU and accuracy in %.
  const QUALITY_LABELS = {
    psnr: "PSNR, whole image",
    psnr_blind: "PSNR, beyond FoV",
    ssim: "SSIM, whole image",
    ssim_blind: "SSIM, beyond FoV",
    miou: "mIoU, whole image",
    miou_in_fov: "mIoU, in FoV",
    miou_beyond_fov: "mIoU, beyond FoV",
    pixel_accuracy: "Pixel accuracy",
  };

  function formatQuality(key, value) {
    if (typeof value !== "number") return String(value);
    if (key.startsWith("psnr")) return `${value.toFixed(2)} dB`;
    if (key.startsWith("miou") || key === "pixel_accuracy") return `${value.toFixed(1)} %`;
    return value.toFixed(4);
  }

  function renderMetrics(result) {
    const m = result.metrics || {};
    const t = m.timings_ms || {};
    const conf = m.mean_confidence || {};
    const sources = m.source_fractions || {};
    const circle = result.fov_circle || m.fov_circle;
    const entries = [
      ["Image", `${result.width}×${result.height} px`],
      ["FoV circle", circle ? `centre (${circle.cx.toFixed(1)}, ${circle.cy.toFixed(1)}), radius ${circle.r.toFixed(1)} px` : "—"],
      ["Blind area", percent(m.blind_fraction)],
      // what the completed image holds: the metrics' own fractions of the frame (source map 0 / 1 / 2)
      ["Observed (kept as sent)", percent(sources.observed)],
      ["Painted by the model", percent(sources.model)],
      ["Painted by the classical fill", percent(sources.fill)],
      ["Mean confidence in FoV", percent(conf.in_fov)],
      ["Mean confidence beyond FoV", percent(conf.beyond_fov)],
      ["Decode", ms(t.decode)],
      ["Prepare", ms(t.prepare)],
      ["Queue wait", ms(t.queue_wait)],
      ["Inference", ms(t.inference)],
      ["Post-processing", ms(t.postprocess)],
      ["Encode", ms(t.encode)],
      ["Total (server)", ms(t.total)],
      ["Batch size", m.batch_size ?? "—"],
      ["Runtime", [m.runtime, m.device, m.precision].filter(Boolean).join(" · ") || "—"],
    ];
    if (m.quality && typeof m.quality === "object") {
      for (const [key, value] of Object.entries(m.quality)) {
        if (value === null || value === undefined) continue;
        entries.push([QUALITY_LABELS[key] || `Quality: ${key}`, formatQuality(key, value)]);
      }
    }
    entries.push(["Request id", result.request_id ?? "—"]);
    els.metrics.replaceChildren();
    for (const [term, value] of entries) {
      const dt = document.createElement("dt");
      dt.textContent = term;
      const dd = document.createElement("dd");
      dd.textContent = String(value);
      els.metrics.append(dt, dd);
    }
  }

  async function render(result, inputBlob) {
    if (inputObjectUrl) URL.revokeObjectURL(inputObjectUrl);
    inputObjectUrl = URL.createObjectURL(inputBlob);
    // completed_image_png (png) or completed_image (jpeg / webp), as completed_image_format says
    const format = result.completed_image_format || "png";
    const completed = pngDataUrl(format === "png" ? result.completed_image_png : result.completed_image, format);
    const labelColor = pngDataUrl(result.label_color_png);
    const stem = source.name.replace(/\.[^.]+$/, "");
    offerDownload(els.downloadCompleted, completed, `${stem}_completed.${format === "jpeg" ? "jpg" : format}`);
    offerDownload(els.downloadLabelColor, result.label_color_png && labelColor, `${stem}_label_color.png`);
    offerDownload(els.downloadLabel, result.label_png && pngDataUrl(result.label_png), `${stem}_label.png`);
    offerDownload(els.downloadConfidence, result.confidence_png && pngDataUrl(result.confidence_png), `${stem}_confidence.png`);
    els.results.hidden = false;
    drawFovCircles(result);
    renderLegend(result.metrics && result.metrics.class_fractions);
    renderMetrics(result);
    const loads = [
      setImage(els.completedImage, completed, "completed image"),
      setImage(els.overlayBase, completed, "completed image"),
      voidShown(labelColor).then((shown) => setImage(els.labelImage, shown, "segmentation")),
    ];
    if (result.confidence_png) {
      els.confidenceFigure.hidden = false;
      loads.push(setImage(els.confidenceImage, pngDataUrl(result.confidence_png), "confidence map"));
    } else {
      els.confidenceFigure.hidden = true;
      els.confidenceImage.removeAttribute("src");
    }
    // The browser may not display every format the service decodes (e.g. TIFF): say so, keep the rest.
    const inputLoad = setImage(els.inputImage, inputObjectUrl, "input").catch(() => {
      setStatus("");
      els.inputImage.alt = "Your browser cannot display this file type; the results below are still valid.";
    });
    await Promise.all([...loads, inputLoad]);
  }

  // ---- view controls ----------------------------------------------------------------------

  function applyOpacity() {
    const value = Number(els.opacity.value);
    els.labelImage.style.opacity = String(value / 100);
    els.opacityValue.textContent = `${value} %`;
    els.opacity.setAttribute("aria-valuetext", `${value} percent`);
  }

  els.opacity.addEventListener("input", applyOpacity);
  els.showFov.addEventListener("change", () => {
    els.results.classList.toggle("hide-fov", !els.showFov.checked);
  });

  els.apiKey.value = sessionStorage.getItem(API_KEY_STORAGE) || "";
  if (els.apiKey.value) askForApiKey();
  els.apiKey.addEventListener("change", () => {
    sessionStorage.setItem(API_KEY_STORAGE, els.apiKey.value.trim());
    loadModelInfo(); // the legend's colours come from a protected route
  });

  applyOpacity();
  loadModelInfo();
  loadSamples();
})();
